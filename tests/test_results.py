"""Result files: every format round-trips through the loader; xarray / pandas views."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mobius_formation.config.scenario import load_scenario
from mobius_formation.results import (
    TRAJECTORY_COLUMNS,
    VARIABLES,
    error_actual_plane,
    from_xarray,
    json_safe,
    load_results,
    to_pandas,
    to_xarray,
    write_results,
)
from mobius_formation.sim.simulate import simulate

ARRAYS = (
    "t",
    "x",
    "y",
    "v",
    "theta",
    "u",
    "omega",
    "rho",
    "s",
    "gamma",
    "nu",
    "Omega",
    "E_abs",
    "V",
    "q",
    "step_t",
    "step_min_D_ratio",
    "barrier_gap",
    "step_log_D_ratio",
)


@pytest.fixture(scope="module")
def res():
    return simulate(load_scenario("paper-sync").replace(t_final=20.0, samples=201), progress=False)


@pytest.fixture(scope="module")
def folder(res, tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    write_results(res, d)
    return d


def _same_problem(p1, p2):
    assert p1.name == p2.name
    assert p1.geometry == p2.geometry
    assert p1.gains == p2.gains
    assert p1.pattern == p2.pattern
    assert p1.plane == p2.plane
    assert p1.t_final == p2.t_final
    assert p1.samples == p2.samples
    assert np.array_equal(p1.graph.edges, p2.graph.edges)
    for k in ("x", "y", "v", "theta"):
        np.testing.assert_array_equal(getattr(p1.initial, k), getattr(p2.initial, k))


def _same_result(r1, r2, rtol=0.0, atol=0.0):
    assert r2.status == r1.status
    assert r2.message == r1.message
    assert r2.stop_time == r1.stop_time and r2.stop_agent == r1.stop_agent
    assert r2.engine == r1.engine
    assert r2.diagnostics == r1.diagnostics
    _same_problem(r1.problem, r2.problem)
    for name in ARRAYS:
        a, b = getattr(r1, name, None), getattr(r2, name, None)
        if a is None and name in ("barrier_gap", "step_log_D_ratio"):
            continue  # older SimulationResult without these fields
        assert b.shape == a.shape, name
        assert b.dtype.kind == a.dtype.kind, name
        np.testing.assert_allclose(b, a, rtol=rtol, atol=atol, err_msg=name)


def test_write_results_writes_every_format(folder):
    for f in (
        "summary.json",
        "scenario.json",
        "trajectory.csv",
        "steps.csv",
        "results.nc",
        "results.mat",
    ):
        assert (folder / f).is_file(), f
    header = (folder / "trajectory.csv").read_text().splitlines()[0]
    assert header == ",".join(TRAJECTORY_COLUMNS)


@pytest.mark.parametrize("source", ["netcdf", "mat"])
def test_binary_formats_round_trip_exactly(res, folder, source):
    _same_result(res, load_results(folder, source))


def test_csv_round_trip(res, folder):
    # CSV holds the state at 17 digits (t at 10); nu, Omega, E_abs, V and q are recomputed.
    _same_result(res, load_results(folder, "csv"), rtol=1e-12, atol=1e-12)


def test_auto_prefers_netcdf_and_falls_back(res, folder, tmp_path):
    _same_result(res, load_results(folder))
    # Without the binary files the loader falls back to the CSV.
    for f in ("summary.json", "scenario.json", "trajectory.csv", "steps.csv"):
        (tmp_path / f).write_bytes((folder / f).read_bytes())
    _same_result(res, load_results(tmp_path), rtol=1e-12, atol=1e-12)


def test_self_describing_files_need_no_json(res, folder, tmp_path):
    for f in ("results.nc", "results.mat"):
        d = tmp_path / f.split(".")[1]
        d.mkdir()
        (d / f).write_bytes((folder / f).read_bytes())
        _same_result(res, load_results(d))


def test_problem_without_scenario_source_round_trips(res, tmp_path):
    import dataclasses

    bare = dataclasses.replace(res, problem=res.problem.replace(source=None))
    write_results(bare, tmp_path)
    assert json.loads((tmp_path / "scenario.json").read_text()) == {}
    _same_result(bare, load_results(tmp_path, "netcdf"))


def test_cli_overrides_are_kept(folder):
    # `run --t-final 20 --samples 201` is not in scenario.json; the summary carries it.
    assert json.loads((folder / "scenario.json").read_text())["simulation"]["t_final"] == 300
    loaded = load_results(folder)
    assert loaded.problem.t_final == 20.0 and loaded.problem.samples == 201


def test_to_xarray_dims_units_attrs(res):
    ds = to_xarray(res)
    assert dict(ds.sizes) == {"time": res.t.size, "agent": res.problem.n, "step": res.step_t.size}
    for name, (dims, units, _, label) in VARIABLES.items():
        assert ds[name].dims == dims
        assert ds[name].attrs["units"] == units
        assert ds[name].attrs["paper_equation"] == label
    assert ds["time"].attrs["units"] == "s"
    np.testing.assert_array_equal(ds["x"].values, res.x)
    np.testing.assert_array_equal(ds["rho_x"].values + 1j * ds["rho_y"].values, res.rho)
    np.testing.assert_array_equal(ds["q_re"].values + 1j * ds["q_im"].values, res.q)
    assert json.loads(ds.attrs["scenario_json"])["name"] == "paper-sync"
    assert json.loads(ds.attrs["summary_json"])["status"] == res.status
    assert ds.attrs["delta_T"] == pytest.approx(res.problem.geometry.delta_T)
    _same_result(res, from_xarray(ds))
    # the method on the result is the same function
    assert res.to_xarray().identical(ds)


def test_to_pandas_long_format(res):
    df = to_pandas(res)
    T, n = res.x.shape
    assert list(df.columns)[: len(TRAJECTORY_COLUMNS)] == list(TRAJECTORY_COLUMNS)
    assert len(df) == T * n
    row = df.iloc[3 * n + 2]
    assert row["agent"] == 2 and row["t"] == res.t[3]
    assert row["x"] == res.x[3, 2] and row["gamma"] == res.gamma[3, 2]
    assert row["rho_y"] == res.rho[3, 2].imag and row["E_abs"] == res.E_abs[3, 2]
    np.testing.assert_array_equal(
        df.pivot(index="t", columns="agent", values="omega").values, res.omega
    )
    assert res.to_pandas().equals(df)


def test_csv_matches_pandas(res, folder):
    import pandas as pd

    csv = pd.read_csv(folder / "trajectory.csv")
    df = to_pandas(res)
    for c in TRAJECTORY_COLUMNS[1:]:
        np.testing.assert_array_equal(csv[c].values, df[c].values, err_msg=c)


def test_error_actual_plane_is_error_primary(res):
    """``e_k = (p_k - c_d) + i r_d e^{i theta_k}``: checked at one sample by hand."""
    g = res.problem.geometry
    e = error_actual_plane(res)
    k, i = 1, 7
    p = complex(res.x[i, k], res.y[i, k])
    expect = (p - g.orbit_center) + 1j * g.orbit_radius * complex(
        math.cos(res.theta[i, k]), math.sin(res.theta[i, k])
    )
    assert e[i, k] == pytest.approx(expect, abs=1e-15)


def test_missing_folder_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_results(tmp_path / "nope")
    with pytest.raises(ValueError):
        load_results(tmp_path, "hdf5")  # type: ignore[arg-type]


def test_result_classes_live_in_results_and_are_the_same_everywhere():
    """The result classes are defined once (``results.data``, the layer below ``sim``: the
    layers themselves are held by ``lint-imports``, see tests/test_layers.py) and the
    package, ``sim.simulate`` and the public API hand on the same objects."""
    import mobius_formation
    import mobius_formation.results as results
    import mobius_formation.sim.simulate as simulate_mod

    assert results.SimulationResult.__module__ == "mobius_formation.results.data"
    assert results.Diagnostics.__module__ == "mobius_formation.results.data"
    assert simulate_mod.SimulationResult is results.SimulationResult
    assert simulate_mod.Diagnostics is results.Diagnostics
    assert mobius_formation.SimulationResult is results.SimulationResult


# ---------------------------------------------------------------------------- safety figures
@pytest.mark.parametrize(
    "log10_d, expect",
    [
        # closed forms of 1 - sqrt(1 - d): d = 3/4 -> 1/2; d -> 0: d/2 (to O(d^2))
        (math.log10(0.75), math.log10(0.5)),
        (-20.0, -20.0 - math.log10(2.0)),
        (-400.0, -400.0 - math.log10(2.0)),  # far below what a double holds
    ],
)
def test_log10_barrier_gap_is_exact(log10_d, expect):
    from mobius_formation.results import log10_barrier_gap

    assert log10_barrier_gap(log10_d) == pytest.approx(expect, abs=1e-13)


def test_summary_headline_keeps_the_margin_where_max_E_ratio_rounds_to_one(res):
    import dataclasses

    d = dataclasses.replace(
        res.diagnostics, min_log10_D_ratio=-17.0, min_barrier_gap=0.5e-17, max_E_ratio=1.0
    )
    s = dataclasses.replace(res, diagnostics=d).summary()
    assert list(s)[:4] == ["status", "success", "message", "safety"]
    h = s["safety"]
    assert s["max_E_ratio"] == 1.0  # the rounded figure ...
    assert h["barrier_gap"] == 0.5e-17  # ... and the headline that is not
    assert h["log10_D_ratio"] == -17.0
    assert h["log10_barrier_gap"] == pytest.approx(-17.0 - math.log10(2.0), abs=1e-13)


def test_compare_runs_reports_differences_and_verdicts(res):
    import dataclasses

    from mobius_formation.results import compare_runs

    same = compare_runs(res, res)
    assert same["final_position_difference_m"] == 0.0 and same["verdicts_agree"]
    x = res.x.copy()
    x[-1, 2] += 3.0
    x[5, 1] += 4.0
    other = dataclasses.replace(
        res,
        x=x,
        diagnostics=dataclasses.replace(res.diagnostics, lyapunov_nonincreasing=False),
    )
    c = compare_runs(res, other)
    assert c["final_position_difference_m"] == pytest.approx(3.0, abs=1e-12)
    assert c["max_position_difference_m"] == pytest.approx(4.0, abs=1e-12)
    assert not c["verdicts_agree"]
    assert c["verdicts"]["lyapunov_nonincreasing"] == {"a": True, "b": False, "agree": False}
    assert c["verdicts"]["status"]["agree"]
    with pytest.raises(ValueError, match="same sample grid"):
        compare_runs(res, dataclasses.replace(res, t=res.t + 1.0))


def test_tolerance_check_round_trips(res, tmp_path):
    import dataclasses

    from mobius_formation.results import compare_runs

    r = dataclasses.replace(res, tolerance_check=json_safe(compare_runs(res, res)))
    write_results(r, tmp_path)
    assert load_results(tmp_path).tolerance_check == r.tolerance_check


def test_mat_names_time_and_units_as_a_struct(res, folder):
    """README: the time vector is ``time`` and ``units`` a struct (``units.x`` is 'm')."""
    from scipy.io import loadmat

    m = loadmat(folder / "results.mat", squeeze_me=True)
    assert "time" in m and "t" not in m
    np.testing.assert_array_equal(m["time"], res.t)
    u = m["units"]
    assert u.dtype.names is not None  # a struct, not a string
    assert str(u["x"].item()) == "m" and str(u["time"].item()) == "s"
    assert str(u["omega"].item()) == VARIABLES["omega"][1]


def test_old_mat_files_with_t_still_load(res, folder, tmp_path):
    """Format 1 wrote ``t`` and ``units`` as JSON; such a file still loads."""
    from scipy.io import loadmat, savemat

    m = loadmat(folder / "results.mat", squeeze_me=False)
    old = {k: v for k, v in m.items() if not k.startswith("__") and k not in ("time", "units")}
    old["t"] = m["time"]
    old["units"] = json.dumps({"x": "m"})
    savemat(tmp_path / "results.mat", old, oned_as="column")
    _same_result(res, load_results(tmp_path, "mat"))


# ---------------------------------------------------------------- results.nc without xarray
def _variants(res):
    """The run as it is, without per-step records, stopped (an int and a float in the global
    attributes, a non-ASCII message, no scenario source), and with no accepted step."""
    import dataclasses

    no_steps = dataclasses.replace(res, step_t=None, step_min_D_ratio=None)
    no_steps.step_log_D_ratio = None
    stopped = dataclasses.replace(
        res,
        status="step_failed",
        stop_time=12.5,
        stop_agent=3,
        message="step size underflow: D/δ_T² = 1e-20 for agent 3 — stopped",
        problem=res.problem.replace(source=None),
    )
    no_accepted = dataclasses.replace(res, step_t=np.zeros(0), step_min_D_ratio=np.zeros(0))
    no_accepted.step_log_D_ratio = np.zeros(0)  # "step" of length 0: a record dimension
    return {"as-run": res, "no-steps": no_steps, "stopped": stopped, "no-accepted": no_accepted}


def _raw_netcdf(path):
    """Everything a NetCDF-3 file holds, read with scipy (no CF decoding by xarray)."""
    from scipy.io import netcdf_file

    def bits(a):  # NaN == NaN by its bits
        a = np.asarray(a)
        return a.dtype.str, a.shape, a.tobytes()

    with netcdf_file(path, "r", mmap=False) as f:
        gattrs = {k: bits(v) for k, v in f._attributes.items()}
        variables = {
            name: (
                v.dimensions,
                v.data.dtype.str,
                v.data.tobytes(),
                {k: bits(a) for k, a in v._attributes.items()},
            )
            for name, v in f.variables.items()
        }
        return f.version_byte, dict(f.dimensions), gattrs, variables


@pytest.mark.parametrize("variant", ["as-run", "no-steps", "stopped", "no-accepted"])
def test_netcdf_writer_is_what_xarray_writes(res, tmp_path, variant):
    """The direct scipy.io writer against xarray's own writer and reader (independent paths):
    the same dimensions, variable dtypes, data bits and attributes (``_FillValue`` included),
    and ``xarray.open_dataset`` gives back exactly ``to_xarray``."""
    import xarray as xr

    from mobius_formation.results import write_netcdf

    r = _variants(res)[variant]
    mine, theirs = tmp_path / "mine.nc", tmp_path / "xarray.nc"
    write_netcdf(r, mine)
    expected = to_xarray(r)
    expected.to_netcdf(theirs, engine="scipy", format="NETCDF3_64BIT")
    raw = _raw_netcdf(mine)
    assert raw[0] == 2  # NetCDF-3 64-bit offset
    assert raw == _raw_netcdf(theirs)
    with xr.open_dataset(mine, engine="scipy") as ds:
        ds.load()
        assert ds.identical(expected)
    assert ds.attrs["message"] == r.message
    assert ("step" in ds.sizes) == (r.step_t is not None)
    # today even the bytes agree (the variable order included)
    assert mine.read_bytes() == theirs.read_bytes()


def test_netcdf_written_by_the_run_folder_loads_back(res, folder):
    import xarray as xr

    with xr.open_dataset(folder / "results.nc") as ds:
        assert ds.load().identical(to_xarray(res))
    _same_result(res, load_results(folder, source="netcdf"))


def test_netcdf_attribute_out_of_int32_range_is_refused(res, tmp_path):
    import dataclasses

    from mobius_formation.results import write_netcdf

    with pytest.raises(ValueError, match="int32"):
        write_netcdf(dataclasses.replace(res, stop_agent=2**40), tmp_path / "r.nc")


@pytest.mark.parametrize("variant", ["as-run", "no-steps", "stopped", "no-accepted"])
def test_netcdf_reader_matches_xarray(res, tmp_path, variant):
    """The loader reads ``results.nc`` with scipy.io; xarray's reader of the same file (one
    written by xarray itself, NaN samples included) gives the same arrays and attributes."""
    import xarray as xr

    from mobius_formation.results.read import _arrays_from_dataset, _arrays_from_netcdf

    r = _variants(res)[variant]
    ds = to_xarray(r)
    ds["x"][3, 1] = np.nan  # a missing sample (the _FillValue) reads back as NaN
    path = tmp_path / "xarray.nc"
    ds.to_netcdf(path, engine="scipy", format="NETCDF3_64BIT")
    arrays, attrs = _arrays_from_netcdf(path)
    with xr.open_dataset(path, engine="scipy") as ref:
        ref.load()
        expect, expect_attrs = _arrays_from_dataset(ref), dict(ref.attrs)
    assert arrays.keys() == expect.keys()
    for k, v in expect.items():
        assert arrays[k].dtype == v.dtype and arrays[k].dtype.isnative, k
        np.testing.assert_array_equal(arrays[k], v, err_msg=k)
    assert np.isnan(arrays["x"][3, 1])
    assert attrs.keys() == expect_attrs.keys()
    for k, v in expect_attrs.items():
        assert type(attrs[k]) is type(v) and attrs[k] == v, k


def test_loading_a_run_folder_does_not_import_xarray(folder):
    code = (
        "import sys\nfrom mobius_formation.results import load_results\n"
        f"r = load_results({str(folder)!r}, source='netcdf')\n"
        "assert r.x.shape[0] > 0\n"
        "print('xarray' in sys.modules, 'pandas' in sys.modules)"
    )
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# ------------------------------------------------ writing a finished result never loses it
def test_an_object_that_is_not_plain_data_is_written_as_null_and_reported(res, tmp_path):
    """Issue 27: an engine object in the engine table (``ChartModes`` crashed 19 of 338 random
    runs after a hand-over) costs that field only: a dataclass is written as its fields, an
    opaque object as null, named in the manifest; every file is written and the folder
    loads."""
    import copy
    import threading

    from mobius_formation.model.chart import ChartModes

    r = copy.copy(res)
    modes = ChartModes(np.array([True, False]), np.array([1.0, -1.0]))
    r.engine = dict(res.engine, first_engine={"modes": modes, "lock": threading.Lock()})
    paths = write_results(r, tmp_path / "out")
    man = json.loads(paths["manifest"].read_text())
    assert man["unwritable_fields"] == [
        "$.engine.first_engine.lock: lock is not plain data; written as null"
    ]
    assert {"summary.json", "trajectory.csv", "results.nc", "results.mat"} <= set(man["files"])
    sm = json.loads(paths["summary"].read_text())
    assert sm["engine"]["first_engine"] == {
        "modes": {"mode": [True, False], "branch": [1.0, -1.0]},
        "lock": None,
    }
    back = load_results(tmp_path / "out")
    np.testing.assert_array_equal(back.x, res.x)


def test_a_file_whose_writer_fails_is_reported_and_the_rest_written(res, tmp_path, monkeypatch):
    from mobius_formation.results import write as results_mod

    def broken(*_a, **_k):
        raise ValueError("simulated bug in the NetCDF writer")

    monkeypatch.setattr(results_mod, "write_netcdf", broken)
    paths = write_results(res, tmp_path / "out")
    assert "netcdf" not in paths
    man = json.loads(paths["manifest"].read_text())
    assert man["write_failures"] == [
        {"file": "results.nc", "error": "ValueError: simulated bug in the NetCDF writer"}
    ]
    assert "results.nc" not in man["files"] and not (tmp_path / "out" / "results.nc").exists()
    back = load_results(tmp_path / "out")  # from results.mat
    np.testing.assert_array_equal(back.x, res.x)


def test_disk_errors_still_propagate(res, tmp_path, monkeypatch):
    """An ``OSError`` means the disk, not a field: the folder is not put in place half
    written (the caller reports it)."""
    from mobius_formation.results import write as results_mod

    def full(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(results_mod, "write_mat", full)
    with pytest.raises(OSError, match="No space left"):
        write_results(res, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "value, expect",
    [
        (np.float64(1.5), 1.5),
        (math.nan, None),
        ([np.int64(3), -math.inf], [3, None]),
        (1 + 2j, [1.0, 2.0]),
        ({"a": np.arange(2)}, {"a": [0, 1]}),
    ],
)
def test_json_safe_converts_plain_data(value, expect):
    assert json_safe(value) == expect


def test_json_safe_is_total_and_names_what_it_dropped():
    from hypothesis import given
    from hypothesis import strategies as st

    @given(
        st.recursive(
            st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=3)),
            lambda kids: st.one_of(
                st.lists(kids, max_size=3),
                st.dictionaries(st.text(max_size=3), kids, max_size=3),
                st.builds(object),
            ),
            max_leaves=12,
        )
    )
    def law(obj):
        problems: list[str] = []
        out = json_safe(obj, problems)
        json.dumps(out, allow_nan=False)  # plain JSON, no NaN
        n_objects = repr(obj).count("<object object")
        assert len(problems) == n_objects

    law()
