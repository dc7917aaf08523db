"""Print the codebase measures issue 36 tracks: config size, the largest class and function in
`vip3d/`, README words and numbers, and import cycles between the project's modules.

    python scripts/code_measures.py            # a table
    python scripts/code_measures.py --json     # the same as JSON

Import cycles are counted on the module graph of `vip3d`, `simscenes` and `renderers`, once with the
imports at module level only and once with every import (those inside functions too).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vip3d", "simscenes", "renderers")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(mod: str, path: Path, modules: dict[str, Path], top_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    if top_level_only:  # imports under `if TYPE_CHECKING:` never run
        nodes = [n for n in nodes if not (isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test))]
        nodes = [n for top in nodes for n in ast.walk(top) if not isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) or n is top]
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for name in names:
            target = _resolve(name, modules)
            if target and target != mod:
                found.add(target)
    return found


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(10000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return sorted(out)


def largest(kind: type, paths: list[Path]) -> tuple[int, str]:
    best = (0, "")
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kind):
                size = node.end_lineno - node.lineno + 1
                if size > best[0]:
                    best = (size, f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
    return best


def over(kind: type, paths: list[Path], limit: int) -> list[str]:
    found = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kind) and node.end_lineno - node.lineno + 1 > limit:
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1})")
    return found


def config_leaves() -> int:
    sys.path.insert(0, str(ROOT))
    from vip3d import config

    def count(cls) -> int:
        total = 0
        for f in dataclasses.fields(cls):
            hint = f.type if not isinstance(f.type, str) else getattr(config, f.type.split("|")[0].strip(), None)
            total += count(hint) if dataclasses.is_dataclass(hint) else 1
        return total

    return count(config.ViP3DConfig)


def measures() -> dict:
    modules = project_modules()
    vip3d_paths = [p for m, p in modules.items() if m.startswith("vip3d")]
    readme = (ROOT / "README.md").read_text()
    prose = re.sub(r"```.*?```", "", readme, flags=re.S)
    graph_top = {m: imports_of(m, p, modules, True) for m, p in modules.items()}
    graph_all = {m: imports_of(m, p, modules, False) for m, p in modules.items()}
    return {
        "config_lines": len((ROOT / "vip3d/config.py").read_text().splitlines()),
        "config_leaf_settings": config_leaves(),
        "largest_class": largest(ast.ClassDef, vip3d_paths),
        "largest_function": largest((ast.FunctionDef, ast.AsyncFunctionDef), vip3d_paths),
        "classes_over_250": over(ast.ClassDef, vip3d_paths, 250),
        "functions_over_60": over((ast.FunctionDef, ast.AsyncFunctionDef), vip3d_paths, 60),
        "readme_words": len(readme.split()),
        "readme_numbers": len(re.findall(r"(?<![\w.])[-+]?\d+(?:[.,]\d+)*%?", prose)),
        "results_readme_words": len((ROOT / "results/README.md").read_text().split()),
        "import_cycles_module_level": cycles(graph_top),
        "import_cycles_all_imports": cycles(graph_all),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args()
    m = measures()
    if args.json:
        print(json.dumps(m, indent=2))
        return
    for key, value in m.items():
        if isinstance(value, list) and value and isinstance(value[0], (list, str)):
            print(f"{key}: {len(value)}")
            for item in value:
                print(f"    {' <-> '.join(item) if isinstance(item, list) else item}")
        elif isinstance(value, list):
            print(f"{key}: {len(value)}")
        elif isinstance(value, tuple):
            print(f"{key}: {value[0]} ({value[1]})")
        else:
            print(f"{key}: {value}")


if __name__ == "__main__":
    main()
