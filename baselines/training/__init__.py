"""The training layer: what the SB3 (``baselines.ppo``), RLlib (``baselines.rllib``) and imitation
(``baselines.imitation``) paths and the evaluation of learned policies share, written once and imported by each.

* ``reward``: ``TrainReward``, the shaped training reward (the evaluation never uses it: it measures the env's infos);
* ``features``: ``FollowerFeatures`` and ``LeaderFeatures``, the learned policies' inputs (functions of one agent's
  own observation);
* ``fixed``: ``make_fixed_policies``, the controllers that fly the agents that do not learn (names of the registry
  ``baselines.controllers``, or a factory);
* ``leaders``: ``batched_leader``, the fixed leader of many formations as one batched policy;
* ``hyperparameters``: ``PPO_DEFAULTS``, the PPO hyper-parameters both trainers start from.

No module here imports a learning library (stable-baselines3, Ray, torch): each library package imports this layer,
and none imports another.
"""
