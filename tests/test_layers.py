"""The layer order of docs/dev/architecture.md, read from the source with ``ast``.

Nothing is imported or executed: every ``import`` and ``from ... import`` statement of
every module of ``platoon_env`` and ``baselines`` is read, inside functions too, and
resolved to the module it names. A module may import its own layer and the layers
below it, never one above; and no two layers may import each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: bottom up; a module may import only from its own layer or one listed before it
LAYERS: tuple[tuple[str, ...], ...] = (
    ("platoon_env.core",),
    ("platoon_env.envs",),
    ("platoon_env.analysis",),
    ("platoon_env.baselines",),
    ("platoon_env.rl",),
    ("platoon_env.jax",),
    ("platoon_env.zoo",),
    ("platoon_env.frameworks", "platoon_env.reports"),
    ("platoon_env.bench",),
    ("platoon_env.cli",),
    # the package root: the public API and the registration, imported by users only
    ("platoon_env",),
)
#: root modules and the layer each one belongs to
ROOT_MODULES = {
    "platoon_env.registration": "platoon_env.core",
    "platoon_env._deprecated": "platoon_env.core",
    "platoon_env._version": "platoon_env.core",
}


def _modules() -> dict[str, Path]:
    """Every module by name; the top-level ``baselines/`` folder is the package
    ``platoon_env.baselines`` (``platoon_env/baselines`` links to it)."""
    out = {}
    for folder, pkg in (("platoon_env", "platoon_env"), ("baselines", "platoon_env.baselines")):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            if rel.parts[0] == "baselines" and folder == "platoon_env":
                continue  # the link: these are the baselines/ folder's files
            name = ".".join((pkg, *rel.parts)).removesuffix(".__init__")
            out[name] = path
    return out


MODULES = _modules()


def layer_of(module: str) -> int:
    """Index in :data:`LAYERS` of the layer ``module`` belongs to (longest prefix)."""
    module = ROOT_MODULES.get(module, module)
    best, best_len = -1, -1
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = i, len(prefix)
    if best < 0:
        raise AssertionError(f"{module} is in no layer of LAYERS")
    return best


def imports_of(module: str) -> list[tuple[int, str]]:
    """(line, imported module) for every import in ``module``, inside functions too."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".") if is_pkg else module.split(".")[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((node.lineno, sub if sub in MODULES else base))
    return [(line, m) for line, m in out if m.split(".")[0] == "platoon_env"]


def climbing_imports() -> list[str]:
    bad = []
    for module in MODULES:
        own = layer_of(module)
        for line, target in imports_of(module):
            if layer_of(target) > own:
                bad.append(f"{MODULES[module].relative_to(ROOT)}:{line}: {module} "
                           f"({LAYERS[own][0]}) imports {target} ({LAYERS[layer_of(target)][0]})")
    return bad


def test_every_module_has_a_layer() -> None:
    for module in MODULES:
        layer_of(module)


def test_no_module_imports_a_layer_above_its_own() -> None:
    bad = climbing_imports()
    assert not bad, "imports that climb a layer:\n" + "\n".join(bad)


def test_no_two_layers_import_each_other() -> None:
    edges = {(layer_of(m), layer_of(t)) for m in MODULES for _, t in imports_of(m)}
    mutual = sorted({tuple(sorted(e)) for e in edges if e[0] != e[1] and e[::-1] in edges})
    assert not mutual, [(LAYERS[a][0], LAYERS[b][0]) for a, b in mutual]


def test_same_tier_packages_do_not_import_each_other() -> None:
    for layer in LAYERS:
        for a in layer:
            for b in layer:
                if a == b:
                    continue
                hits = [f"{m}:{line} -> {t}" for m in MODULES if m.startswith(a + ".") or m == a
                        for line, t in imports_of(m) if t == b or t.startswith(b + ".")]
                assert not hits, hits


def test_no_file_name_used_twice() -> None:
    seen: dict[str, list[str]] = {}
    for module, path in MODULES.items():
        if path.name not in ("__init__.py", "__main__.py"):
            seen.setdefault(path.name, []).append(module)
    assert {k: v for k, v in seen.items() if len(v) > 1} == {}


def test_the_root_is_thin() -> None:
    root = sorted(p.name for p in (ROOT / "platoon_env").glob("*.py"))
    assert len(root) <= 8, root


@pytest.mark.parametrize("source, expected", [
    ("from platoon_env.cli.main import main", "platoon_env.cli"),
    ("from platoon_env.baselines import make_baseline", "platoon_env.baselines"),
])
def test_layer_of_resolves_prefixes(source: str, expected: str) -> None:
    # the checker itself: a deliberate climb is found, a module in no layer is refused
    target = ast.parse(source).body[0].module  # type: ignore[attr-defined]
    assert LAYERS[layer_of(target)][0] == expected
    assert layer_of("platoon_env.cli.main") > layer_of("platoon_env.core.sim")
    with pytest.raises(AssertionError, match="in no layer"):
        layer_of("numpy.linalg")
