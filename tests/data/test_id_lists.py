"""Id lists of the CLIs: inline, from a file (@FILE), and malformed."""
import pytest

from texpose.data.io import DataError, parse_id_list


def test_id_lists_inline_in_a_file_and_too_long_for_a_file_name(tmp_path):
    assert parse_id_list(None) is None
    assert parse_id_list("3,8, 17") == [3, 8, 17]
    f = tmp_path / "ids.txt"
    f.write_text("4\n9 18,\n")
    assert parse_id_list("@" + str(f)) == [4, 9, 18]  # a file of ids: explicit, with @
    many = ",".join(map(str, range(400)))  # longer than a file name may be (ENAMETOOLONG)
    assert parse_id_list(many) == list(range(400))
    with pytest.raises(DataError, match="integer ids"):
        parse_id_list("3,x")
