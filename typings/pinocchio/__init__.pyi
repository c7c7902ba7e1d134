# Local, deliberately loose stub for pinocchio (the `pin` wheel): its bindings are compiled (Boost.Python), ship
# no .pyi, and install under cmeel.prefix/, which only a code-running .pth puts on sys.path. Every name is Any.
from typing import Any

def __getattr__(name: str) -> Any: ...
