"""codegen's own exception types."""
from __future__ import annotations


class CodegenError(RuntimeError):
    """Generating or compiling the library failed; the message names the command and its stderr."""


class CompilerNotFound(CodegenError):
    """The C compiler could not be run."""


class CompileError(CodegenError):
    """The C compiler ran and failed."""
