"""The PyBullet navigation simulator: `gymnasium.make("SesaNav-v0", config=SimConfig(...))`.

`make_env` (in `common.sim.wrappers`) gives the policy's view of it: the depth stack and P_t.
"""

import gymnasium

ENV_ID = "SesaNav-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="common.sim.env:NavEnv")
