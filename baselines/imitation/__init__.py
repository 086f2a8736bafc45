"""The NMPC as a teacher: expert demonstrations (``demos``: recording, per-agent format; ``dataset``: the Minari
export), behaviour cloning (``bc``) and DAgger (``dagger``) into an SB3 policy, and the click commands
(``commands``: ``formation-env demos`` and ``formation-env imitate``).

The seed ranges of demonstrations and DAgger rollouts are in ``seeds``: all below the evaluation seeds (1_000_000 on),
so that no policy is ever evaluated on a start it was trained on.
"""
