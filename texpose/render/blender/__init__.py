"""The Blender adapter: the only texpose code that imports bpy (lazily, in the
worker process started by :mod:`texpose.render.runner`).

- :mod:`.scene`: the persistent Cycles scene updated per frame from a plan;
- :mod:`.worker`: ``python -m texpose.render.blender.worker JOB SHARD``.
"""
