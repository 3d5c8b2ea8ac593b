"""Synthetic MV-YCB scenes (FixCam, WiggleCam, MovingCam): rigs, physics, environment, rendering.

Modules: ``rigs`` (camera rigs, per-scene seeds), ``physics`` (pybullet drop into the bowl),
``environment`` (procedural panoramas, bowl textures, lights), ``render`` (pyrender offscreen:
RGB, depth, masks; importing it picks the OpenGL platform) and ``scene`` (``synthesize_scene``).
"""
