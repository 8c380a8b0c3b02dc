"""FloDiff: a diffusion policy over waypoints conditioned on the sketch (FloNa's FloDiff, sketch for floor plan).

``model`` (condition encoder, 1-D conditional U-Net, distance head), ``train`` (imitation of the expert's
demonstrations), ``agent`` (the ``flodiff`` plugin: sampling, controller, STOP rule). See ``weights/flodiff.md``.
"""
