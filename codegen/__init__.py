"""Stage 2: the model's CasADi functions as C, compiled into build/libgbmpc.so with a manifest."""
from .errors import CodegenError, CompileError, CompilerNotFound
from .library import BuildResult, build

__all__ = ["build", "BuildResult", "CodegenError", "CompileError", "CompilerNotFound"]
