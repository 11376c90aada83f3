"""Neural texture learner (TexPose sec. 3.2): object-centric field, shell sampler,
losses, trainer, renders. Baking uses :func:`load_texture_field` and
:meth:`TextureField.query_static`."""
from .field import FieldConfig, TextureField, load_texture_field
from .frame import FieldFrame

__all__ = ["FieldConfig", "FieldFrame", "TextureField", "load_texture_field"]
