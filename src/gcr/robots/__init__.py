"""Real-robot hardware: cameras (``gcr.robots.cameras``)."""
