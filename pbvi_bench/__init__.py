"""pbvi-bench: generalization and certified-uncertainty benchmark for learned MuJoCo controllers.

Importing the package registers every `pbvi/...` id with Gymnasium::

    import gymnasium
    import pbvi_bench

    env = gymnasium.make("pbvi/SwimmerHeavy-v0")

A process that never imported pbvi_bench (a `spawn` worker: the default on macOS and Windows, or
`SubprocVecEnv(start_method="spawn")`) does not know the ids; give it the module-prefixed id,
`gymnasium.make("pbvi_bench:pbvi/SwimmerHeavy-v0")`, which imports the package first (see
`pbvi_bench.tasks.register_all`).
"""

from importlib.metadata import PackageNotFoundError, version

from pbvi_bench import dmc  # noqa: F401  (registers the DeepMind Control Suite's bodies with `envs`)
from pbvi_bench.tasks import register_all

try:
    __version__ = version("pbvi-bench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

register_all()
