"""camera: frames from a MuJoCo render of world state, a video file, or a webcam."""
