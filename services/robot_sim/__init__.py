"""robot-sim: one simulated robot in its task scene (MuJoCo), driven by joint commands."""
