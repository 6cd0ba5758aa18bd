"""The speed-accuracy study (`physgaia_env.tradeoff`), `physgaia tradeoff`, and quality budgets
chosen from a stored study (`physgaia_env.quality.resolve_quality`).

The study runs on the analytic block scene at two tiny presets ("coarse": 8 cells, "fine": 12)
for 2 frames, in this process; the env pool lets the CLI test and the budget env reuse its
worlds, so Taichi compiles each preset once for the whole file.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from physgaia_env import quality, scenes, tradeoff
from physgaia_env.cli import main
from physgaia_env.data.episode import Episode
from physgaia_env.env import PhysGaiaEnv
from physgaia_env.quality import PRESETS, QualityPreset, StaleStudyError, resolve_quality
from physgaia_env.wrappers import RecordEpisode

from conftest import block_scene

COARSE = QualityPreset("coarse", grid_cells=8, particles_per_cell_axis=2, cfl=0.5, max_substeps_per_frame=2000)
FINE = QualityPreset("fine", grid_cells=12, particles_per_cell_axis=2, cfl=0.5, max_substeps_per_frame=2000)
IMAGE = dict(width=16, height=18, cameras=["train_0"])


@pytest.fixture(scope="module")
def block_study():
    return tradeoff.study(block_scene(), [COARSE], finest=FINE, frames=2, seeds=(0, 1), **IMAGE)


@pytest.fixture
def tiny_presets(monkeypatch):
    """COARSE and FINE as named presets (what a budget may choose and the CLI accepts)."""
    monkeypatch.setitem(PRESETS, "coarse", COARSE)
    monkeypatch.setitem(PRESETS, "fine", FINE)


def test_study_reports_cost_errors_floor_and_solver_measures(block_study):
    s = block_study
    assert s["study_version"] == tradeoff.STUDY_VERSION and s["scene"] == "Block" and s["solvers"] == ["mpm"]
    assert s["solver_source_sha256"] == tradeoff.solver_source_hash(["mpm"]) and s["finest"] == "fine"
    assert list(s["rows"]) == ["coarse", "fine"] and s["seeds"] == [0, 1] and s["extent_m"] > 0.15  # the 0.2 m cube
    for row in s["rows"].values():
        assert row["sim_s_per_frame"] > 0 and row["render_s_per_frame"] > 0 and row["substeps_per_frame"] >= 1
        assert set(row["grids"]) == {"mpm"} and row["grid_cells_total"] > 0 and row["cloth_vertices"] == 0  # no cloth, one grid
        assert row["peak_rss_mb"] is None  # in-process: not measured
        assert row["solver"]["mpm"]["volume_change_max"] >= 0
    fine, coarse = s["rows"]["fine"], s["rows"]["coarse"]
    assert fine["points"] > coarse["points"]  # 12 cells sample more particles than 8
    # the finest against itself: every error exactly 0
    assert fine["error"]["body_com_error_m"] == {"mean": 0.0, "max": 0.0} and fine["error"]["td_m"] == 0.0
    assert fine["error"]["auop_mean"] == 0.0 and fine["solver"]["mpm"]["kinetic_energy_relative_error"] == 0.0
    # a coarser preset: positive error, also as a fraction of the extent
    assert coarse["error"]["body_com_error_m"]["mean"] > 0 and coarse["error"]["td_m"] > 0
    assert coarse["error"]["td_fraction"] == pytest.approx(coarse["error"]["td_m"] / s["extent_m"])
    assert coarse["error"]["td_by_kind_m"]["particle"] == pytest.approx(coarse["error"]["td_m"])
    # the floor: the same preset with the second seed is another particle sampling, so not 0
    for row in (fine, coarse):
        assert row["floor"]["td_m"] > 0 and row["floor"]["body_com_error_m"]["mean"] > 0
    assert fine["error"]["orientation_error_deg"] is None  # no rigid body in the block scene
    assert s["convergence_order"] == {}  # one preset below the finest: no pair of successive errors


def test_runs_use_each_seed_and_the_floor_is_another_sampling():
    runs = tradeoff.simulate(block_scene(), COARSE, frames=1, seeds=(0, 1), **IMAGE)
    assert [r.seed for r in runs] == [0, 1] and not np.array_equal(runs[0].positions[0], runs[1].positions[0])


def test_a_failing_isolated_run_names_its_preset_and_cause():
    with pytest.raises(RuntimeError, match="preset 'coarse': KeyError.*unknown PhysGaia scene 'NoSuchScene'"):
        tradeoff.simulate_isolated("NoSuchScene", COARSE, frames=1, **IMAGE)


def test_convergence_order_is_the_log_ratio_of_errors_over_cell_sizes():
    def row(res, com, td):
        return {"resolution": res, "error": {"body_com_error_m": {"mean": com}, "td_m": td}}

    order = tradeoff._orders(row(16, 0.04, 0.1), row(32, 0.01, 0.1))
    assert order["body_com"] == pytest.approx(2.0) and order["td"] == pytest.approx(0.0)


def test_cli_writes_json_plot_and_table(block_study, tiny_presets, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(scenes.SCENES, "Block", scenes.SceneEntry("tests.conftest", "block", ("elastic",), ("mpm",), "360"))
    monkeypatch.setattr(scenes, "load_scene", lambda name, overrides=None: block_scene())
    argv = ["tradeoff", "Block", "--presets", "coarse", "--finest", "fine", "--frames", "2", "--seeds", "0", "1",
            "--width", "16", "--height", "18", "--cameras", "train_0", "--in-process", "--out", str(tmp_path)]
    assert main(argv) == 0
    written = json.loads((tmp_path / "Block_tradeoff.json").read_text())
    assert (tmp_path / "Block_tradeoff.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list(written["rows"]) == ["coarse", "fine"] and written["rows"]["fine"]["error"]["td_m"] == 0.0
    # the same simulation as the module's study (deterministic per seed): the same errors
    assert written["rows"]["coarse"]["error"]["td_m"] == pytest.approx(block_study["rows"]["coarse"]["error"]["td_m"])
    out = capsys.readouterr().out
    assert "COM err %" in out and "coarse" in out
    assert main(argv[:2] + ["--frames", "0", "--in-process", "--out", str(tmp_path)]) == 2  # a usage error, one line


# ---------------------------------------------------------------------------- budgets
def synthetic_study(tmp_path, *, sha=None, scene="Block", coarse_preset=COARSE):
    """A stored study of the block scene: coarse 5 % error at 0.1 s/frame, fine 0 at 1 s/frame."""
    def row(preset, error, seconds):
        return {"preset": dataclasses.asdict(preset), "sim_s_per_frame": seconds,
                "error": {"body_com_error_fraction": {"mean": error / 2, "max": error}}}

    study = {"study_version": tradeoff.STUDY_VERSION, "scene": scene, "solvers": ["mpm"], "finest": "fine", "frames": 2,
             "solver_source_sha256": sha or tradeoff.solver_source_hash(["mpm"]), "measured_utc": "2026-12-20T00:00:00Z",
             "rows": {"coarse": row(coarse_preset, 0.05, 0.1), "fine": row(FINE, 0.0, 1.0)}}
    path = tmp_path / "tradeoff.json"
    path.write_text(json.dumps({"study_version": tradeoff.STUDY_VERSION, "scenes": {scene: study}}))
    return path


def test_error_budget_picks_the_cheapest_preset_meeting_it(tiny_presets, tmp_path):
    path = synthetic_study(tmp_path)
    preset, info = resolve_quality({"max_error": 0.06}, block_scene(), path)
    assert preset is COARSE and info["preset"] == "coarse"
    chosen = info["chosen_by"]
    assert chosen["budget"] == {"max_error": 0.06} and chosen["error"] == 0.05 and chosen["metric"] == quality.BUDGET_ERROR_METRIC
    assert chosen["study_version"] == tradeoff.STUDY_VERSION and set(chosen["candidates"]) == {"coarse", "fine"}
    assert resolve_quality({"max_error": 0.02}, block_scene(), path)[0] is FINE
    assert resolve_quality({"max_error": 0.02, "max_seconds_per_frame": 2}, block_scene(), path)[0] is FINE


def test_time_budget_picks_the_most_accurate_preset_within_it(tiny_presets, tmp_path):
    path = synthetic_study(tmp_path)
    assert resolve_quality({"max_seconds_per_frame": 0.5}, block_scene(), path)[0] is COARSE
    preset, info = resolve_quality({"max_seconds_per_frame": 5}, block_scene(), path)
    assert preset is FINE and "most accurate" in info["chosen_by"]["reason"]
    with pytest.raises(ValueError, match="no preset of scene 'Block' meets"):
        resolve_quality({"max_seconds_per_frame": 0.5, "max_error": 0.01}, block_scene(), path)


@pytest.mark.parametrize("budget, message", [
    ({"max_eror": 0.02}, r"unknown key\(s\) \['max_eror'\]; give one or both of \['max_error', 'max_seconds_per_frame'\]"),
    ({}, "give one or both"),
    ({"max_error": -1}, "'max_error' must be a positive finite number"),
    ({"max_error": float("nan")}, "positive finite"),
    ({"max_seconds_per_frame": True}, "positive finite"),
])
def test_bad_budgets_are_refused(tiny_presets, tmp_path, budget, message):
    with pytest.raises(ValueError, match=message):
        resolve_quality(budget, block_scene(), synthetic_study(tmp_path))


def test_stale_or_missing_studies_are_refused_naming_the_rerun(tiny_presets, tmp_path):
    rerun = "python benchmarks/bench_tradeoff.py --scenes Block"
    with pytest.raises(StaleStudyError, match="other sources of its solvers") as error:
        resolve_quality({"max_error": 0.1}, block_scene(), synthetic_study(tmp_path, sha="0" * 64))
    assert rerun in str(error.value)
    changed = dataclasses.replace(COARSE, cfl=0.4)
    with pytest.raises(StaleStudyError, match="preset 'coarse' with other settings"):
        resolve_quality({"max_error": 0.1}, block_scene(), synthetic_study(tmp_path, coarse_preset=changed))
    with pytest.raises(ValueError, match=f"no row for scene 'Block'.*{rerun}"):
        resolve_quality({"max_error": 0.1}, block_scene(), synthetic_study(tmp_path, scene="Cow"))
    with pytest.raises(ValueError, match=f"no stored speed-accuracy study at .*{rerun}"):
        resolve_quality({"max_error": 0.1}, block_scene(), tmp_path / "absent.json")


def test_solver_sources_cover_the_family_closure():
    names = {p.name for p in tradeoff.solver_source_files(["mpm"])}
    assert {"mpm_family.py", "mpm.py", "mpm_scene.py", "family.py", "layout_cache.py"} <= names
    assert "xpbd.py" not in names and "xpbd.py" in {p.name for p in tradeoff.solver_source_files(["xpbd"])}
    assert tradeoff.solver_source_hash(["mpm"]) != tradeoff.solver_source_hash(["xpbd"])


def test_env_info_and_episode_say_which_preset_a_budget_chose(block_study, tiny_presets, monkeypatch, tmp_path):
    monkeypatch.setattr(quality, "STUDY_PATH", synthetic_study(tmp_path))
    env = PhysGaiaEnv(block_scene(), quality={"max_error": 0.1}, **IMAGE)  # coarse: the pooled world of the study
    assert env.preset is COARSE
    recorder = RecordEpisode(env, tmp_path / "episodes")
    _, info = recorder.reset(seed=0)
    assert info["quality"]["preset"] == "coarse" and info["quality"]["chosen_by"]["budget"] == {"max_error": 0.1}
    *_, info = recorder.step(np.zeros(recorder.action_space.shape))
    assert info["quality"]["chosen_by"]["error"] == 0.05
    episode = Episode(recorder.finish())
    assert episode.quality == "coarse"
    assert episode.solver_settings["quality_chosen_by"]["budget"] == {"max_error": 0.1}
    recorder.close()
    assert PhysGaiaEnv(block_scene(), quality="draft", **IMAGE).quality_info == {"preset": "draft", "chosen_by": None}


def test_shipped_study_matches_the_installed_solvers_and_presets():
    """A solver or preset change without rerunning benchmarks/bench_tradeoff.py fails here."""
    data = json.loads(quality.STUDY_PATH.read_text())
    assert data["study_version"] == tradeoff.STUDY_VERSION and data["scenes"]
    for name, study in data["scenes"].items():
        assert name in scenes.SCENES and study["solvers"] == sorted(scenes.SCENES[name].solvers)
        assert study["solver_source_sha256"] == tradeoff.solver_source_hash(study["solvers"]), (
            f"{name}: solver sources changed since the stored study; rerun python benchmarks/bench_tradeoff.py --scenes {name}")
        for preset, row in study["rows"].items():
            if preset in PRESETS:
                assert row["preset"] == dataclasses.asdict(PRESETS[preset]), f"{name}: preset {preset!r} changed; rerun"
            # what the scene allocated: a grid for each grid solver it uses and none other (a cloth scene no MPM
            # grid, only its colliders' SDF), cloth vertices only with xpbd
            assert set(study["solvers"]) & {"mpm", "flip", "smoke"} <= set(row["grids"]) <= set(study["solvers"]), (name, row["grids"])
            assert (row["cloth_vertices"] > 0) == ("xpbd" in study["solvers"]), (name, preset)
            assert row["peak_rss_mb"] > 0
        assert set(data["scenes_without_rows"]) == set(scenes.SCENES) - set(data["scenes"])


def test_a_point_set_born_after_the_first_frame_is_refused_naming_start(monkeypatch):
    def unborn(scene, preset, *, frames, seeds, **_):  # a pour whose points do not exist yet at the first frame
        n = 4
        return [tradeoff.Run(preset.name, seed, np.zeros((frames + 1, n, 3), np.float32), np.zeros((frames + 1, n), bool),
                             np.zeros(n, np.int32), np.full(n, 3, np.uint8), np.zeros(0, np.int32), np.zeros((frames + 1, 0, 7)),
                             [], [0.1] * frames, [0.1] * frames, [1] * frames, {}) for seed in seeds]

    monkeypatch.setattr(tradeoff, "simulate", unborn)
    with pytest.raises(ValueError, match=r"no points alive at the first recorded frame \(frame 0.*--start"):
        tradeoff.study(block_scene(), [COARSE], finest=FINE, frames=1)


def test_pooled_density_averages_blocks_of_cells_and_counts_cells_past_the_grid_as_still_air():
    from types import SimpleNamespace

    density = np.arange(24, dtype=np.float32).reshape(4, 3, 2)
    pooled = tradeoff.pooled_density((SimpleNamespace(density=density),), grid_cells=4, target_cells=2)
    assert pooled.shape == (2, 2, 1)
    assert pooled[0, 0, 0] == pytest.approx(density[:2, :2, :2].mean())
    assert pooled[1, 1, 0] == pytest.approx(density[2:, 2:, :].sum() / 8)  # half the block lies past the grid
    twice = tradeoff.pooled_density((SimpleNamespace(density=density),) * 2, grid_cells=4, target_cells=2)
    np.testing.assert_allclose(twice, 2 * pooled)  # volumes on one grid add
    assert tradeoff.pooled_density((), grid_cells=4, target_cells=2) is None
    with pytest.raises(ValueError, match="cannot be pooled onto 3"):
        tradeoff.pooled_density((SimpleNamespace(density=density),), grid_cells=4, target_cells=3)


def test_density_l1_is_relative_to_the_finest_smoke_skips_empty_frames_and_crops_a_rounded_up_cell():
    from types import SimpleNamespace

    truth = np.zeros((3, 4, 4, 4), np.float32)
    truth[1, 1, 1, 1] = truth[2, 1, 1, 1] = 2.0  # frame 0 holds no smoke: not scored
    run = np.zeros((3, 5, 4, 4), np.float32)  # one more cell along x (rounded up): still air, cropped
    run[1, 1, 1, 1] = 2.0
    run[2, 1, 1, 1], run[2, 2, 1, 1] = 1.0, 1.0  # half the smoke moved a cell: L1 = (1 + 1) / 2
    error = tradeoff.density_l1(SimpleNamespace(density=run), SimpleNamespace(density=truth))
    assert error == {"mean": pytest.approx(0.5), "max": pytest.approx(1.0)}
    assert tradeoff.density_l1(SimpleNamespace(density=None), SimpleNamespace(density=truth)) is None


def test_a_finest_run_made_once_has_no_floor_of_its_own(block_study):
    result = tradeoff.study(block_scene(), [COARSE], finest=FINE, frames=1, seeds=(0, 1), finest_seeds=(0,), **IMAGE)
    coarse, fine = result["rows"]["coarse"], result["rows"]["fine"]
    assert result["finest_seeds"] == [0] and fine["floor"] is None and coarse["floor"]["td_m"] > 0
    assert coarse["error"]["density_l1_relative"] is None  # no smoke in the block scene
    with pytest.raises(ValueError, match="finest_seeds must"):
        tradeoff.study(block_scene(), [COARSE], finest=FINE, frames=1, seeds=(0, 1), finest_seeds=(1,))
