"""One vocabulary: the core's outcome schema is what every loop, table and file uses."""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import _core
from evs._schema import FIELDS, markdown_table
from evs.result import from_arrow

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "python" / "evs"

SPATIAL = evs.StackScenario(
    evs.Stack(
        evs.Robot.free_flyer(),
        [(2.0, 0.5, 0.3), (3.0, -0.5, 0.3), (2.5, 0.0, -0.4), (2.2, -0.3, 0.5)],
        [evs.ImagePoint(i) for i in range(4)],
    ),
    (0.0,) * 6,
    desired_pose=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
    duration=1.0,
)
SCENARIOS = {
    "2x2 ideal": evs.Scenario(duration=2.0),
    "2x2 real": evs.Scenario(duration=2.0, camera=evs.Camera(pixel_noise=0.5)),
    "planar stack": evs.StackScenario.paper().replace(duration=2.0),
}


def test_docs_table_is_the_schema():
    text = (ROOT / "docs" / "outcomes.md").read_text()
    start = text.index("| column | role |")
    end = text.index("<!-- end of the schema table -->")
    assert text[start:end] == markdown_table()


def test_schema_fields_are_well_formed():
    names = [f["name"] for f in FIELDS]
    assert len(set(names)) == len(names)
    for f in FIELDS:
        assert f["role"] in ("input", "outcome")
        assert f["shape"] in ("scalar", "pose", "feature", "input", "gain")
        np.dtype(f["dtype"])
        assert set(f["loops"]) <= {"bearing_range", "stack"} and f["loops"]
        assert f["description"] and "\n" not in f["description"]


def _sweep(sc: object, n: int = 6) -> evs.SweepResult:
    pose = np.asarray(sc.initial_pose)  # type: ignore[attr-defined]
    poses = pose + 0.05 * np.arange(n)[:, None] * (np.arange(len(pose)) == 0)
    return evs.sweep(sc, poses, progress=False, seed=3)  # type: ignore[arg-type]


@pytest.mark.parametrize("case", [*SCENARIOS, "spatial stack"])
def test_every_loop_reports_exactly_the_schema(case):
    sc = SCENARIOS.get(case, SPATIAL)
    layout = sc._layout
    sizes = {
        "scalar": (),
        "pose": (len(layout.pose),),
        "feature": (len(layout.features),),
        "input": (len(layout.inputs),),
    }
    res = _sweep(sc)
    expected = {f["name"] for f in FIELDS if layout.loop in f["loops"]}
    assert set(res.columns) == expected
    for f in FIELDS:
        if f["name"] in expected and f["shape"] != "gain":
            col = res.columns[f["name"]]
            assert col.dtype == np.dtype(f["dtype"]), f["name"]
            assert col.shape == (len(res), *sizes[f["shape"]]), f["name"]
    # The trajectory carries the outcome fields under the same names, with the same values.
    tr = evs.simulate(sc.replace(initial_pose=res.initial_pose[2]), seed=3, index=2)
    assert tr.samples == len(tr) == res.samples[2]
    for name in ("final_pose", "final_features", "final_error", "peak_input", "min_range"):
        np.testing.assert_allclose(getattr(tr, name), res.columns[name][2], rtol=0, atol=1e-9)
    assert res.end_time[2] == tr.t[-1] == (tr.samples - 1) * sc.dt
    # The flat table splits vector columns by the layout's labels and reads back whole.
    df = res.to_pandas()
    assert f"final_features_{layout.features[0]}" in df and f"peak_input_{layout.inputs[-1]}" in df
    back = from_arrow(res.to_arrow())
    for name in expected:
        np.testing.assert_array_equal(back.columns[name], res.columns[name])


def test_old_names_read_with_a_deprecation_warning():
    res = _sweep(SCENARIOS["2x2 ideal"])
    for old, new in (("final_s", "final_features"), ("peak_abs_u", "peak_input")):
        with pytest.warns(DeprecationWarning, match=f"'{old}' is deprecated: use '{new}'"):
            assert getattr(res, old) is res.columns[new]
        with pytest.warns(DeprecationWarning):
            assert res.columns[old] is res.columns[new]
        assert old in res.columns
    stack = _sweep(SCENARIOS["planar stack"])
    with pytest.warns(DeprecationWarning, match="'peak_u' is deprecated"):
        assert stack.peak_u is stack.columns["peak_input"]
    with pytest.warns(DeprecationWarning, match="'steps_run' is deprecated: use 'samples'"):
        np.testing.assert_array_equal(stack.steps_run, stack.samples - 1)
    tr = evs.simulate(SCENARIOS["planar stack"])
    with pytest.warns(DeprecationWarning):
        assert tr.steps_run == tr.samples - 1 == SCENARIOS["planar stack"].steps
    with pytest.warns(DeprecationWarning):
        assert tr.final_s is tr.final_features and tr.peak_u is tr.peak_input
    tr2 = evs.simulate(SCENARIOS["2x2 ideal"])
    with pytest.warns(DeprecationWarning):
        np.testing.assert_array_equal(tr2.final_s, tr2.s[-1])
    with pytest.warns(DeprecationWarning):
        assert tr2.peak_abs_u is tr2.peak_input
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert "final_features" in res.columns and res.final_features is not None


def _rename_to_old(table, renames):
    out = table.rename_columns([renames.get(c, c) for c in table.column_names])
    return out.replace_schema_metadata(table.schema.metadata)


def test_files_with_the_old_column_names_load(tmp_path):
    pa = pytest.importorskip("pyarrow")

    res = _sweep(SCENARIOS["2x2 ideal"])
    table = res.to_arrow()
    old = {
        c: c.replace("final_features", "final_s").replace("peak_input", "peak_abs_u")
        for c in table.column_names
    }
    back = from_arrow(_rename_to_old(table, old))
    for name in res.columns:
        np.testing.assert_array_equal(back.columns[name], res.columns[name])
    # A stack table of the previous version: final_s_i, peak_u_i, steps_run, and final_error
    # as the norm ‖s − s*‖₂.
    sc = SCENARIOS["planar stack"]
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi], [6.0, 3.0, 0.0]])
    res = evs.sweep(sc, poses, progress=False)
    assert res.samples[1] == 0 and res.samples[0] > 1
    table = res.to_arrow()
    old = {
        c: c.replace("final_features", "final_s").replace("peak_input", "peak_u")
        for c in table.column_names
    }
    table = _rename_to_old(table, old)
    keep = [c for c in table.column_names if not c.startswith("final_error") and c != "samples"]
    table = table.select(keep)
    norm = np.linalg.norm(res.final_error, axis=1)
    steps = np.maximum(res.samples - 1, 0)
    table = table.append_column("final_error", pa.array(norm)).append_column(
        "steps_run", pa.array(steps)
    )
    table = table.replace_schema_metadata(res.to_arrow().schema.metadata)
    back = from_arrow(table)
    for name in res.columns:
        np.testing.assert_allclose(back.columns[name], res.columns[name], rtol=0, atol=1e-15)


def test_plot_methods_share_names_and_return_conventions():
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.axes import Axes

    for sc in (SCENARIOS["2x2 ideal"], SCENARIOS["planar stack"]):
        tr = evs.simulate(sc)
        for name in ("plot_inputs", "plot_features", "plot_path"):
            assert isinstance(getattr(tr, name)(), Axes), name
            _, ax = plt.subplots()
            assert getattr(tr, name)(ax=ax) is ax, name
        res = _sweep(sc)
        for name in ("plot_basin", "plot_convergence_time_histogram", "plot_success_vs_gain"):
            _, ax = plt.subplots()
            assert getattr(res, name)(ax=ax) is ax, name
    tr = evs.simulate(SCENARIOS["planar stack"])
    with pytest.warns(DeprecationWarning, match="'plot_controls' is deprecated"):
        assert isinstance(tr.plot_controls(), Axes)
    plt.close("all")


def _module_imports(path: Path) -> set[str]:
    """The evs modules ``path`` imports when it is imported (not inside functions or
    ``if TYPE_CHECKING:``)."""
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
    return out & {p.stem for p in PACKAGE.glob("*.py")}


def test_no_import_cycle_and_no_function_local_evs_imports_of_cycles():
    graph = {p.stem: _module_imports(p) for p in PACKAGE.glob("*.py")}

    def reach(start: str) -> set[str]:
        seen: set[str] = set()
        todo = [start]
        while todo:
            for m in graph.get(todo.pop(), ()):
                if m not in seen:
                    seen.add(m)
                    todo.append(m)
        return seen

    cycles = sorted(m for m in graph if m in reach(m))
    assert cycles == [], f"modules on an import cycle: {cycles}"
    # A function-local import of a module that imports this one would hide a cycle.
    for p in PACKAGE.glob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    if isinstance(inner, ast.ImportFrom) and inner.level == 1 and inner.module:
                        m = inner.module.split(".")[0]
                        assert p.stem not in reach(m) | {m}, (
                            f"{p.name}:{inner.lineno} imports {m} inside a function, "
                            f"and {m} imports {p.stem}"
                        )


def test_the_schema_is_the_cores():
    assert list(FIELDS) == list(_core.outcome_schema())
