"""The type stubs (mvrefine/_mvrefine.pyi) name what the module has: every class,
function and constant, and every public method and property of each class; and every
class and function has a docstring."""

import ast
from pathlib import Path

import mvrefine
from mvrefine import _mvrefine

STUBS = Path(__file__).resolve().parents[1] / "mvrefine" / "_mvrefine.pyi"


def stubbed():
    """Top-level names of the stubs, and each class' member names."""
    tree = ast.parse(STUBS.read_text())
    names, members = set(), {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            names.add(node.name)
            members[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)} | {
                n.target.id for n in node.body if isinstance(n, ast.AnnAssign)}
        elif isinstance(node, ast.FunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.AnnAssign) and not node.target.id.startswith("_"):
            names.add(node.target.id)
        elif isinstance(node, ast.AnnAssign) and node.target.id == "__version__":
            names.add(node.target.id)
    return names, members


def test_the_stubs_name_what_the_module_has():
    names, members = stubbed()
    public = {n for n in dir(_mvrefine) if not n.startswith("_")} | {"__version__"}
    assert names == public, (names ^ public)
    assert set(mvrefine.__all__) == public
    for cls in [c for c in public if isinstance(getattr(_mvrefine, c), type) and not issubclass(getattr(_mvrefine, c), BaseException)]:
        have = {m for m in vars(getattr(_mvrefine, cls)) if not m.startswith("_")}
        assert have <= members[cls], f"{cls}: not in the stubs: {have - members[cls]}"
        assert members[cls] - {"__init__", "__len__"} <= have, f"{cls}: stubbed but missing: {members[cls] - have}"


def test_every_class_and_function_has_a_docstring():
    for name in mvrefine.__all__:
        thing = getattr(mvrefine, name)
        if callable(thing):
            assert thing.__doc__ and len(thing.__doc__) > 20, name
