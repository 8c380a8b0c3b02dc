"""SkeNavigator (SPEC section 6): RMD map descriptors, the DAGP goal predictor and a GRU policy; and its ablations.

- ``rmd``: the ray-based map descriptor (torch, batched).
- ``model``: the network (encoders, DAGP, GRU actor-critic), one class for the full model and the ablations.
- ``train``: the trainer (BC, DAgger, PPO with the goal loss), ``python -m skena_baselines.skenavigator.train``.
- ``agent``: the agent plugins ``skenavigator``, ``skenavigator-map``, ``skenavigator-depth``, ``skenavigator-rgbd``,
  which load the checkpoints shipped in ``weights/``.
"""
