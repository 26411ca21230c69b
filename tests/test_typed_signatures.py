"""The engine's function signatures say what they take and return: `Any` stays rare.

Every ``Any`` in a parameter, ``*args``, ``**kwargs`` or return annotation of a
function (or method) under ``engine/`` counts, as ``Any`` or ``typing.Any``, nested in
a generic (``dict[str, Any]``, ``NDArray[Any]``) or inside a string annotation.  JSON
metadata is typed by ``TypedDict``s of its shape or :data:`engine.jsontypes.JSONValue`,
duck-typed objects by ``Protocol``s; the few ``Any`` left are those a typed signature
cannot avoid.  The count is read from the source with :mod:`ast`.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "engine"
#: the most ``Any`` the engine's signatures may hold
MAX_ANY = 20


def _any_in(annotation: ast.expr) -> int:
    """How many times ``Any`` occurs in one annotation, string annotations parsed too."""
    n = 0
    for node in ast.walk(annotation):
        if isinstance(node, ast.Name) and node.id == "Any":
            n += 1
        elif isinstance(node, ast.Attribute) and node.attr == "Any":
            n += 1
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            try:
                n += _any_in(ast.parse(node.value, mode="eval").body)
            except SyntaxError:
                n += node.value.count("Any")
    return n


def _annotations(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> list[ast.expr]:
    a = fn.args
    params = [*a.posonlyargs, *a.args, *a.kwonlyargs, *(x for x in (a.vararg, a.kwarg) if x)]
    return [x for x in (*(p.annotation for p in params), fn.returns) if x is not None]


def any_in_signatures(tree: ast.AST) -> list[tuple[int, str, int]]:
    """``(line, function, count)`` for each function of ``tree`` with ``Any`` in its signature."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = sum(_any_in(x) for x in _annotations(node))
            if n:
                out.append((node.lineno, node.name, n))
    return out


def test_the_count_sees_every_kind_of_annotation() -> None:
    """Not blind to what the rule is for: nested, qualified, string, ``*args``/``**kwargs``, returns."""
    source = (
        "def f(a: dict[str, Any], /, b: 'list[Any]', *c: typing.Any, d: int, **e: Any) -> tuple[Any, ...]:\n"
        "    x: Any = 1\n"
        "class C:\n"
        "    async def g(self, y: Mapping[str, 'Any']) -> None: ...\n"
        "def h(z: object) -> 'NDArray[np.float64]': ...\n"
    )
    assert any_in_signatures(ast.parse(source)) == [(1, "f", 5), (4, "g", 1)]


def test_at_most_max_any_in_engine_signatures() -> None:
    trees = {path: ast.parse(path.read_text(), str(path)) for path in sorted(ENGINE.rglob("*.py"))}
    assert len(trees) > 80  # the whole engine is read
    offenders = [(f"{path.relative_to(ROOT)}:{line} {name}", n)
                 for path, tree in trees.items() for line, name, n in any_in_signatures(tree)]
    total = sum(n for _, n in offenders)
    listing = "\n".join(f"  {where} {n}" for where, n in offenders)
    assert total <= MAX_ANY, (
        f"{total} `Any` in engine function signatures (at most {MAX_ANY}); use a TypedDict, a Protocol, "
        f"engine.jsontypes.JSONValue, object or a concrete numpy type instead:\n{listing}")
