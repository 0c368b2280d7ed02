"""`gymnasium.make` finds the env in a fresh interpreter that never imported the package.

Gymnasium 1.x dropped the `gymnasium.envs` entry-point group (`load_plugin_envs`, gone in 1.0);
its supported form is a module-qualified id, `"common.sim:SesaNav-v0"`, which imports
`common.sim` (and so registers the env) on the way."""

import subprocess
import sys

CODE = """
import sys, gymnasium
assert "common.sim" not in sys.modules
env = gymnasium.make("common.sim:SesaNav-v0")
obs, _ = env.reset(seed=0)
print(env.spec.id, sorted(obs))
env.close()
"""


def test_a_fresh_interpreter_makes_the_env_by_its_qualified_id():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("SesaNav-v0 ")
