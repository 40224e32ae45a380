# petsc4py ships no type information before 3.20: this stub (typings/, mypy_path) names its
# classes so that a PETSc vector is not any value, and leaves their members untyped.
from typing import Any

__version__: str

def init(*args: Any, **kwargs: Any) -> None: ...
def get_config() -> dict[str, Any]: ...
