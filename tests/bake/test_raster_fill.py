import numpy as np

from texpose.bake import fill_atlas, nearest_fill, push_pull, rasterise_uv


def test_rasterise_texel_centres_exact():
    # one triangle covering the lower-left half of a 4x4 grid (x right, y down)
    px = np.array([[0.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    face, bary = rasterise_uv(px, np.array([[0, 1, 2]]), 4)
    ii, jj = np.mgrid[0:4, 0:4]
    expect = (jj + 0.5) <= (ii + 0.5)  # centres on or below the diagonal
    np.testing.assert_array_equal(face >= 0, expect)
    # barycentrics reproduce the texel centres
    pts = np.einsum("hwk,kc->hwc", bary, px)
    np.testing.assert_allclose(pts[expect], np.stack([jj + 0.5, ii + 0.5], -1)[expect], atol=1e-9)


def test_rasterise_area_matches_uv_area():
    rng = np.random.default_rng(0)
    px = rng.uniform(5, 250, size=(30, 2))
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    face, _ = rasterise_uv(px, faces, 256, chunk=100)  # tiny chunks exercise the chunk loop
    for f in range(3):
        a, b, c = px[faces[f]]
        area = abs(np.cross(b - a, c - a)) / 2
        assert abs((face == f).sum() - area) < 0.05 * area + 2 * np.sqrt(area) * 2


def test_nearest_fill_band_and_push_pull():
    img = np.zeros((32, 32, 3), np.float32)
    mask = np.zeros((32, 32), bool)
    mask[8:16, 8:16] = True
    img[8:16, 8:16] = [0.2, 0.4, 0.6]
    mask[20:24, 20:30] = True
    img[20:24, 20:30] = [0.8, 0.1, 0.1]
    out, valid = nearest_fill(img, mask, band_px=3)
    assert valid[5, 12] and not valid[2, 2]
    np.testing.assert_allclose(out[5, 12], [0.2, 0.4, 0.6])  # copied from the chart above
    full = fill_atlas(img, mask, band_px=3)
    np.testing.assert_array_equal(full[mask], img[mask])  # chart texels untouched
    assert full.min() > 0.05  # nothing left black
    lo, hi = img[mask].min(0), img[mask].max(0)  # fill values are means of chart colours
    assert (full >= lo - 1e-5).all() and (full <= hi + 1e-5).all()


def test_push_pull_odd_sizes():
    img = np.zeros((37, 23, 3), np.float32)
    mask = np.zeros((37, 23), bool)
    mask[3, 4] = True
    img[3, 4] = 0.5
    out = push_pull(img, mask)
    np.testing.assert_allclose(out, 0.5, atol=1e-5)
