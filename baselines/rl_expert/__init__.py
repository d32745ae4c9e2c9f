"""The Roach-like RL expert (``rl_expert``): SB3 PPO on ``CatUrban-Teacher-v0`` with Roach's
reward and endings, a Roach-shaped CNN features extractor and a Beta action distribution.

``distribution`` (the Beta distribution and the policy that uses it), ``model`` (the
features extractor and the size presets), ``env`` (the training env: observation,
Roach's endings, the held-out routes), ``config`` (``RLTrainConfig``, the flags of
``cat-gym train rl``), ``train`` (the PPO run), ``agent`` (the benchmark agent).
"""
