"""The installed distribution: its free PyPI name, one abi3 wheel for CPython 3.9 and later, and
``py.typed`` with stubs of the native module that name everything it holds."""

import ast
import importlib.metadata as md
import inspect
from pathlib import Path

import intervene
from intervene import _core


def test_the_distribution_is_intervene_marl_as_an_abi3_wheel_with_types():
    dist = md.distribution("intervene-marl")
    tags = [line.split(": ", 1)[1] for line in dist.read_text("WHEEL").splitlines() if line.startswith("Tag: ")]
    assert tags and all(t.startswith("cp39-abi3-") for t in tags), tags
    files = {str(f) for f in dist.files}
    assert {"intervene/py.typed", "intervene/_core.pyi"} <= files, sorted(files)
    assert Path(intervene.__file__).parent.joinpath("py.typed").exists()


def test_the_stubs_name_every_class_method_and_constant_of_the_native_module():
    stub = ast.parse(Path(intervene.__file__).parent.joinpath("_core.pyi").read_text())
    stubbed = {}
    for node in stub.body:
        if isinstance(node, ast.ClassDef):
            stubbed[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
        elif isinstance(node, ast.AnnAssign):
            stubbed[node.target.id] = None
        elif isinstance(node, ast.FunctionDef):
            stubbed[node.name] = None
    public = {n for n in dir(_core) if not n.startswith("_")}
    assert public == set(stubbed), public ^ set(stubbed)
    for name, members in stubbed.items():
        obj = getattr(_core, name)
        if inspect.isclass(obj):
            native = {m for m in dir(obj) if not m.startswith("_")}
            assert native == members - {"__init__"}, (name, native ^ (members - {"__init__"}))
