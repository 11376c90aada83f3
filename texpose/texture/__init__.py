"""Neural texture learner (TexPose sec. 3.2): object-centric field, shell sampler,
losses, trainer, renders. Baking uses :func:`load_texture_field` and
:meth:`TextureField.query_static`.

Names are resolved lazily so that ``texpose --help`` does not import torch."""
import importlib

_EXPORTS = {"FieldConfig": ".config", "TextureField": ".field", "load_texture_field": ".field",
            "FieldFrame": ".frame"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
