# formation_env paper-5 (leader + 5 followers) as a BenchMARL task (baselines/benchmarl/task.py).
# scenario: a built-in scenario name (default: the task's name, paper_5 -> paper-5)
scenario: paper-5
# episode length in control steps (null: the scenario's max_cycles, 800 = 40 s at 20 Hz)
max_steps: null
# a condition of the robustness suite (baselines/suite.py: nominal, noise, loss, delay, mass, mass-followers,
# airframe, wind, motor-lag, thrust-loss, failure, random-start, random-path), or null for the plain env
condition: null
# extra env options (formation_env.EnvConfig fields), applied over the condition's
options: {}
# infos returned per agent (formation_env.torchrl.INFO_KEYS), logged by BenchMARL at episode ends
infos: [formation_error, slot_error, termination_reason]
# include the global state (parallel_env.state()) for centralised critics (MAPPO, MASAC, QMIX mixers)
state: true
