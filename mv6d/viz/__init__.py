"""Pure drawing helpers (numpy + OpenCV, no OpenGL): pose overlays, labels, legends, title bands."""
