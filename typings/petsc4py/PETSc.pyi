# The classes of petsc4py.PETSc this project's contracts name (Vec, Mat, SNES, KSP, PC):
# nominal types whose members stay untyped; every other name of the module is Any.
from typing import Any

class _Object:
    def __init__(self, *args: Any, **kwargs: Any) -> None: ...
    def __getattr__(self, name: str) -> Any: ...

class Vec(_Object):
    Option: Any
    Type: Any
    def __getitem__(self, index: Any) -> Any: ...
    def __setitem__(self, index: Any, value: Any) -> None: ...
    def __len__(self) -> int: ...

class Mat(_Object):
    Structure: Any
    InfoType: Any
    Option: Any
    Type: Any
    AssemblyType: Any

class SNES(_Object):
    ConvergedReason: Any
    Type: Any

class KSP(_Object):
    ConvergedReason: Any
    Type: Any

class PC(_Object):
    Type: Any

class Error(Exception):
    ierr: int

def __getattr__(name: str) -> Any: ...
