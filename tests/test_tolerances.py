"""No tolerance in tests/ is a bare number: each comes from tests/tolerances.py, which derives it, or is exact.

Every tests/**/*.py is parsed; a finding names file:line. Flagged, where it holds a nonzero number outside a
call into `tol` (the tolerances module: a count or a magnitude passed to it is no tolerance) and outside an
index:
- the value of an `atol`, `rtol`, `abs`, `rel`, `abs_tol` or `rel_tol` keyword;
- a positional tolerance: the 3rd and 4th argument of allclose / isclose / assert_allclose, the 2nd and 3rd
  of pytest.approx;
- a name such a tolerance reads that the file only ever assigns such a number.
Also flagged: an allclose / isclose (numpy, torch, math) that leaves a tolerance to its default (numpy's and
torch's rtol 1e-5 and atol 1e-8, assert_allclose's rtol 1e-7), a bare number too. torch.testing.assert_close
(its defaults are its dtype's) and pytest.approx may default.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
HELPER = TESTS / "tolerances.py"
KEYWORDS = {"atol", "rtol", "abs", "rel", "abs_tol", "rel_tol"}
# function name -> (positions of its tolerances, the keywords whose default is not exact)
POSITIONAL = {"allclose": ((2, 3), ("rtol", "atol")), "isclose": ((2, 3), ("rtol", "atol")),
              "assert_allclose": ((2, 3), ("rtol",)), "approx": ((1, 2), ())}
MATH_ISCLOSE = ("rel_tol",)


def _name(func: ast.expr) -> str:
    return func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""


def _numbers(node: ast.expr) -> list[ast.Constant]:
    """The nonzero numeric literals of an expression, leaving out calls into `tol` and subscripts."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and _name(node.func.value) == "tol":
        return []
    if isinstance(node, ast.Subscript):
        return _numbers(node.value)
    if isinstance(node, ast.Constant):
        is_number = isinstance(node.value, (int, float)) and not isinstance(node.value, bool)
        return [node] if is_number and node.value != 0 else []
    return [n for child in ast.iter_child_nodes(node) for n in _numbers(child)]


def _literal_names(tree: ast.Module) -> set[str]:
    """Names whose every assignment in the file is an expression of numbers alone (no call, no other name)."""
    values: dict[str, list[ast.expr]] = {}
    for node in ast.walk(tree):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) and node.value else []
        for target in targets:
            if isinstance(target, ast.Name):
                values.setdefault(target.id, []).append(node.value)
    only_numbers = lambda v: _numbers(v) and not any(isinstance(n, (ast.Name, ast.Call, ast.Attribute)) for n in ast.walk(v))  # noqa: E731
    return {name for name, vs in values.items() if all(only_numbers(v) for v in vs)}


def bare_tolerances(source: str, where: str) -> list[str]:
    """'where:line: what' for each tolerance of the Python `source` that is a bare number or a numeric default."""
    tree = ast.parse(source, filename=where)
    literal_names = _literal_names(tree)
    found = []

    def check(value: ast.expr, what: str) -> None:
        if _numbers(value) or (isinstance(value, ast.Name) and value.id in literal_names):
            found.append(f"{where}:{value.lineno}: {what} is a bare number ({ast.unparse(value)})")

    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = _name(node.func)
        given = {k.arg for k in node.keywords}
        for keyword in node.keywords:
            if keyword.arg in KEYWORDS:
                check(keyword.value, f"{name}({keyword.arg}=...)")
        if name in POSITIONAL and not (name == "isclose" and _name(getattr(node.func, "value", node.func)) == "math"):
            positions, not_exact = POSITIONAL[name]
            for index, keyword in zip(positions, ("rtol", "atol") if name != "approx" else ("rel", "abs")):
                if index < len(node.args):
                    check(node.args[index], f"{name}'s positional {keyword}")
                    given.add(keyword)
            for keyword in not_exact:
                if keyword not in given:
                    found.append(f"{where}:{node.lineno}: {name}(...) leaves {keyword} to its numeric default")
        elif name == "isclose":  # math.isclose
            for keyword in MATH_ISCLOSE:
                if keyword not in given:
                    found.append(f"{where}:{node.lineno}: math.isclose(...) leaves {keyword} to its numeric default")
    return found


def test_every_tolerance_is_derived_or_exact():
    found = [f for path in sorted(TESTS.rglob("*.py")) if path != HELPER
             for f in bare_tolerances(path.read_text(), str(path.relative_to(TESTS.parent)))]
    assert not found, "tolerances that are bare numbers (derive them in tests/tolerances.py):\n" + "\n".join(found)


@pytest.mark.parametrize(("line", "flagged"), [
    ("np.testing.assert_allclose(a, b, atol=1e-5)", True),
    ("np.testing.assert_allclose(a, b, 0, 2e-3)", True),
    ("torch.allclose(a, b)", True),  # the defaults rtol 1e-5, atol 1e-8
    ("np.testing.assert_allclose(a, b, rtol=0)", False),  # atol's default is exact
    ("torch.allclose(a, b, rtol=0, atol=tol.summed(64, m, torch.float32))", False),
    ("pytest.approx(x, abs=3 * tol.rounded(m, torch.float16))", True),
    ("torch.testing.assert_close(a, b)", False),
    ("pytest.approx(x)", False),
])
def test_the_check_flags_bare_numbers_and_numeric_defaults(line, flagged):
    assert bool(bare_tolerances(line, "probe.py")) == flagged, bare_tolerances(line, "probe.py")
