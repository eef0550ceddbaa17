"""edge_app: ego-centric people, groups and target perception for service robots."""
__version__ = "0.1.0"

# The config tree is assembled first: every package's settings module imports `param`
# from it, so whichever submodule is imported first, the order is always the same.
from edge_app import config as _config  # noqa: E402,F401
