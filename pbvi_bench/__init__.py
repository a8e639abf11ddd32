"""pbvi-bench: generalization and certified-uncertainty benchmark for learned MuJoCo controllers.

Importing the package registers every `pbvi/...` id with Gymnasium::

    import gymnasium
    import pbvi_bench

    env = gymnasium.make("pbvi/SwimmerHeavy-v0")
"""

from importlib.metadata import PackageNotFoundError, version

from pbvi_bench.tasks import register_all

try:
    __version__ = version("pbvi-bench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

register_all()
