"""Controllers: joint state + target hole → joint rates, behind one interface.

Like python-can's interfaces, a controller is chosen by name from configuration; the evaluator,
the daemon and the bridge demo all go through `make_controller`.
"""

from boomd.controllers.base import Controller, available, make_controller, register

# Importing the modules registers their controllers.
from boomd.controllers import resolved_rate as _resolved_rate  # noqa: F401,E402
from boomd.controllers import ik_controllers as _ik_controllers  # noqa: F401,E402
from boomd import policy as _policy  # noqa: F401,E402  (policy:PATH)

__all__ = ["Controller", "available", "make_controller", "register"]
