"""The PyBullet navigation simulator: `gymnasium.make("SesaNav-v0", config=SimConfig(...))`.

From code that has not imported this package, `gymnasium.make("common.sim:SesaNav-v0")`: Gymnasium
1.x imports the module named before the colon (it no longer loads `gymnasium.envs` entry points).

`make_env` (in `common.sim.wrappers`) gives the policy's view of it: the depth stack and P_t.
"""

import gymnasium

ENV_ID = "SesaNav-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="common.sim.env:NavEnv")
