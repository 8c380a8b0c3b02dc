"""sketchnav: the training-free sketch navigator (``agent.SketchNavAgent``)."""
