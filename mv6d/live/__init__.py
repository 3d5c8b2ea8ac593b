"""Live RGB-D frames from real cameras (Intel RealSense, through pyrealsense2).

- ``mv6d.live.realsense``: :class:`~mv6d.live.realsense.RealSenseSource`, one multi-view frame
  (a ``SceneRecord``) per group of camera frames with nearest timestamps, from connected
  cameras by serial number; per-camera status (connected, frame age, dropped frames).
- ``mv6d.live.recording``: recordings without hardware: ``write_recording`` writes one RealSense
  recording file per camera from a rendered scene (pyrealsense2's software device and recorder),
  and :class:`~mv6d.live.recording.RecordingSource` plays a folder of such files (or of files
  recorded by ``mv6d record`` from real cameras) back as the same kind of source.

pyrealsense2 is an optional dependency (``pip install 'mv6d[realsense]'``, Linux x86-64 wheels):
it is imported only when a camera or a recording is opened, never by importing this package.
"""

from __future__ import annotations

__all__ = ["INSTALL_HINT"]

INSTALL_HINT = "pip install 'mv6d[realsense]'"
"""How to install pyrealsense2, named by every error about it being missing."""
