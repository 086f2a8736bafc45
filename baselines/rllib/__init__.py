"""Multi-agent PPO on Ray RLlib's new API stack (the ``[rllib]`` extra): a leader module and one follower module
shared by every follower, trained on the batched world.

* ``env``: ``FormationMultiAgentEnv``, B formations of ``formation_env.vector_env`` per env-runner call, and
  ``policy_mapping_fn``;
* ``module``: ``FormationPPOModule`` (RLlib's default PPO module with a small initial action noise);
* ``runner``: ``FormationEnvRunner`` (sample counts per module);
* ``config``: ``RLlibTrainConfig`` and the module names (no Ray); ``algorithm``: ``build_ppo_config``;
* ``callbacks``: formation-episode metrics;
* ``checkpoints``, ``train``: run folders, checkpoints, the training loop (``formation-env rllib train``);
* ``policy``: ``make_rllib_policies(env, path, leader)``, checkpoints as plain per-agent policies;
* ``bench``: sampling benchmarks (``formation-env rllib bench env|runners``).

The policy inputs and the reward are the training layer's (``baselines.training``: ``FollowerFeatures``,
``LeaderFeatures``, ``TrainReward``, the batched fixed leader), shared with the SB3 path; nothing here imports
``baselines.ppo`` or stable-baselines3. Nothing here is imported by ``formation_env`` or by the rest of ``baselines``
unless RLlib is asked for.
"""
