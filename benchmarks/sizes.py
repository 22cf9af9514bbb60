"""The longest modules and functions of segtopo (the house rule: modules <= ~800 lines,
functions <= ~150 lines, docstrings included).

    python benchmarks/sizes.py [--top 10]
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "segtopo"
MODULE_LIMIT, FUNCTION_LIMIT = 800, 150


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--top", type=int, default=10)
    args = p.parse_args(argv)
    modules, functions = [], []
    for f in sorted(PKG.rglob("*.py")):
        text = f.read_text()
        rel = f.relative_to(PKG.parent).as_posix()
        modules.append((text.count("\n"), rel))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                functions.append((node.end_lineno - first + 1, f"{rel}:{node.lineno} {node.name}"))
    modules.sort(reverse=True)
    functions.sort(reverse=True)
    print(f"longest modules (limit ~{MODULE_LIMIT} lines):")
    for n, name in modules[: args.top]:
        print(f"  {n:5d}  {name}")
    print(f"longest functions (limit ~{FUNCTION_LIMIT} lines):")
    for n, name in functions[: args.top]:
        print(f"  {n:5d}  {name}")
    over = [m for m in modules if m[0] > MODULE_LIMIT] + [f for f in functions
                                                          if f[0] > FUNCTION_LIMIT]
    print("all within the limits" if not over else f"{len(over)} over the limits")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
