"""Rendering: pure-Python job specs, per-frame plans and recipes (no bpy), and
the Blender adapter in :mod:`texpose.render.blender` (the only code importing bpy,
run in worker processes by :func:`texpose.render.runner.run_job`).

Entry points: :func:`texpose.render.spec.load_job`, :func:`texpose.render.runner.run_job`,
``texpose render`` (:mod:`texpose.render.cli`), :func:`texpose.render.contact_sheet.contact_sheet`.
"""
