"""Multi-agent PPO on Ray RLlib's new API stack (the ``[rllib]`` extra): a leader module and one follower module
shared by every follower, trained on the batched world.

* ``env``: ``FormationMultiAgentEnv``, B formations of ``formation_env.vector_env`` per env-runner call, and
  ``policy_mapping_fn``;
* ``features``: the leader's and followers' policy inputs;
* ``module``: ``FormationPPOModule`` (RLlib's default PPO module with a small initial action noise);
* ``runner``: ``FormationEnvRunner`` (sample counts per module);
* ``config``: ``RLlibTrainConfig`` and ``build_ppo_config``;
* ``callbacks``: formation-episode metrics;
* ``checkpoints``, ``train``: run folders, checkpoints, the training loop (``formation-env rllib train``);
* ``policy``: ``make_rllib_policies(env, path, leader)``, checkpoints as plain per-agent policies;
* ``bench``: sampling benchmarks (``formation-env rllib bench env|runners``).

Nothing here is imported by ``formation_env`` or by the rest of ``baselines`` unless RLlib is asked for.
"""
