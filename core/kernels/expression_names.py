"""The names of the model-file expression grammar, without SymPy.

Validating a model file (:mod:`semidae.core.models.model_file`) only needs to know which names
are taken by the grammar; a process that then finds the built model in the model cache
(:mod:`semidae.core.kernels.stored`) never imports SymPy. :mod:`semidae.core.kernels.expressions`
builds its function table over exactly these names (checked when it is imported).
"""

from __future__ import annotations

#: the callable functions of the grammar (their SymPy builders: ``expressions.FUNCTIONS``)
FUNCTION_NAMES = ("sqrt", "exp", "log", "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
                  "abs", "min", "max", "sign", "clip", "softclip", "where")
#: constants every expression may use besides the file's own
BUILTIN_CONSTANT_NAMES = ("pi",)
#: names a model file may not declare (functions, builtins, the time symbol)
RESERVED = frozenset(FUNCTION_NAMES) | frozenset(BUILTIN_CONSTANT_NAMES) | {"t"}
