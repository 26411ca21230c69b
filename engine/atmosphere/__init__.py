"""Line-by-line telluric synthesis, site atmospheres and climatology."""
