"""Prepare a clone of the repository for mutation testing of the compiled kernels.

mutmut does not mutate decorated functions, and a mutant's trampoline cannot be compiled
by numba. This script rewrites ``capswarm_qp/backends/compiled.py`` in the clone given
as its argument so that every kernel is a plain function compiled after its definition
(``name = jit(name)`` at the end of the module), and points ``[tool.mutmut]`` at that
module and the tests that run it. Run mutmut there with ``NUMBA_DISABLE_JIT=1``: numba's
``njit`` then returns the function itself, so each kernel runs as Python through its
trampoline (see ``tests/mutation.md``)::

    git clone -q . /tmp/kernel-mutants
    python tests/mutation_kernel.py /tmp/kernel-mutants
    cd /tmp/kernel-mutants && NUMBA_DISABLE_JIT=1 mutmut run --max-children 2

``--fast`` selects only the kernel and ball tests (``FAST``): in pure Python the dual
Newton, nearest and smoothness tests take minutes for each surviving mutant.

The tests of the one compiled signature per kernel and of numba's cache are deselected
there: they read numba's dispatcher, which a Python function does not have.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

MODULE = Path("capswarm_qp/backends/compiled.py")
TESTS = ["tests/test_kernel.py", "tests/test_kernel_inputs.py", "tests/test_balls.py",
         "tests/test_newton_step.py", "tests/test_nearest.py", "tests/test_dual_newton.py",
         "tests/test_smooth.py"]
#: The fast selection: the kernels' own tests against numpy references.
FAST = TESTS[:4]
#: Tests of numba's dispatchers and cache, which a Python function does not have.
DESELECTED = ["tests/test_kernel.py::test_one_compiled_variant_whatever_the_arguments",
              "tests/test_kernel_inputs.py::test_integer_ridge_or_tolerance_use_the_one_"
              "compiled_variant",
              "tests/test_kernel_inputs.py::test_imports_where_numba_cannot_cache"]


def rewrite_module(text: str) -> str:
    """``@jit`` removed from every kernel, each compiled after its definition."""
    names = re.findall(r"^@jit\ndef (\w+)\(", text, flags=re.M)
    if not names:
        raise SystemExit(f"{MODULE}: no '@jit' kernels found")
    body = re.sub(r"^@jit\n(?=def )", "", text, flags=re.M)
    tail = "".join(f"{name} = jit({name})\n" for name in names)
    return f"{body.rstrip()}\n\n\n{tail}"


def rewrite_config(text: str, tests_run: list[str] = TESTS) -> str:
    """``[tool.mutmut]`` over the kernel module and the tests ``tests_run``."""
    only = f'only_mutate = ["{MODULE.as_posix()}"]\n'
    tests = "pytest_add_cli_args_test_selection = [" + ", ".join(
        f'"{t}"' for t in tests_run) + "]\n"
    deselect = "".join(f', "--deselect", "{t}"' for t in DESELECTED)
    args = f'pytest_add_cli_args = ["-n", "0", "-p", "no:cacheprovider", "-x", "-q"{deselect}]\n'

    out, n = re.subn(r"^only_mutate = \[.*?\]\n", only, text, flags=re.M | re.S)
    out, k = re.subn(r"^pytest_add_cli_args_test_selection = \[.*?\]\n", tests, out,
                     flags=re.M | re.S)
    out, a = re.subn(r"^pytest_add_cli_args = \[.*?\]\n", args, out, flags=re.M | re.S)
    if (n, k, a) != (1, 1, 1):
        raise SystemExit("pyproject.toml: [tool.mutmut] lacks only_mutate, "
                         "pytest_add_cli_args_test_selection or pytest_add_cli_args")
    return out


def main(argv: list[str]) -> None:
    fast = "--fast" in argv
    rest = [a for a in argv if a != "--fast"]
    if len(rest) != 1:
        raise SystemExit("usage: python tests/mutation_kernel.py [--fast] CLONE")
    root = Path(rest[0])
    module, config = root / MODULE, root / "pyproject.toml"
    if not (module.is_file() and config.is_file()):
        raise SystemExit(f"{root}: not a clone of the repository (no {MODULE} or "
                         "pyproject.toml); usage: python tests/mutation_kernel.py [--fast] CLONE")
    module.write_text(rewrite_module(module.read_text()))
    config.write_text(rewrite_config(config.read_text(), FAST if fast else TESTS))
    print(f"{root}: kernels of {MODULE} compiled after definition; run "
          "NUMBA_DISABLE_JIT=1 mutmut run there")


if __name__ == "__main__":
    main(sys.argv[1:])
