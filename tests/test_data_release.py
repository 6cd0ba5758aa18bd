"""PhysGaia release layout: export with the release's quirks, import, and the round trip."""

from __future__ import annotations

import json
import re

import imageio.v3 as iio
import numpy as np
import pytest

from physgaia_env.data import Episode, export_release, import_release, validate
from physgaia_env.data.release import ReleaseFormatError
from physgaia_env.data.writer import EpisodeHeader, EpisodeWriter, FrameData
from physgaia_env.env import PhysGaiaEnv
from physgaia_env.render.camera import Camera
from physgaia_env.wrappers.recording import RecordEpisode

WIDTH, HEIGHT, STEPS = 32, 36, 2


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    env = PhysGaiaEnv("JellyParty", quality="draft", width=WIDTH, height=HEIGHT, observations=("rgb", "depth", "mask"))
    recorder = RecordEpisode(env, tmp_path_factory.mktemp("episode"))
    recorder.reset(seed=1)
    for step in range(STEPS):
        recorder.step(np.full(recorder.action_space.shape, 0.5 * (step + 1), np.float32))
    return Episode(recorder.finish())


@pytest.fixture(scope="module")
def release(episode, tmp_path_factory):
    return export_release(episode, tmp_path_factory.mktemp("release") / "falling_jelly")


def _ply(path):
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    count = int(header.split(b"element vertex ")[1].split(b"\n")[0])
    names = [line.split()[-1].decode() for line in header.splitlines() if line.startswith(b"property")]
    dtype = [(n, "<f4") for n in names[:6]] + [(n, "u1") for n in names[6:]]
    return names, np.frombuffer(body, dtype=dtype, count=count)


def test_export_writes_the_release_layout(episode, release):
    n_frames = len(episode)
    files = {p.relative_to(release).as_posix() for p in release.rglob("*") if p.is_file()}
    for camera in (0, 3, 4, 5):
        assert {f"render/train/{camera}_{f:03d}.png" for f in range(1, n_frames + 1)} <= files
    for camera in (1, 2):
        assert {f"render/test/{camera}_{f:03d}.png" for f in range(1, n_frames + 1)} <= files
    for name in ("camera_info_train_mono.json", "camera_info_train.json", "camera_info_train_multi.json", "camera_info_test.json"):
        assert name in files
    assert "particles/jelly_0/particles_frame_0001.json" in files and "point_cloud.ply" in files
    cameras_in = lambda name: sorted({int(f["file_path"].split("/")[-1].split("_")[0]) for f in json.loads((release / name).read_text())["frames"]})  # noqa: E731
    assert cameras_in("camera_info_train_mono.json") == [0]
    assert cameras_in("camera_info_train.json") == [0, 3]
    assert cameras_in("camera_info_train_multi.json") == [0, 3, 4, 5]
    assert cameras_in("camera_info_test.json") == [1, 2]
    image = iio.imread(release / "render/test/2_003.png")
    np.testing.assert_array_equal(image, episode.rgb("test_2", 2))


def test_release_quirks_are_what_the_loaders_expect(episode, release):
    """Recompute the cameras the way the PhysGaia loaders do and compare with ours."""
    meta = json.loads((release / "camera_info_train_multi.json").read_text())
    for entry in meta["frames"]:
        number, frame = (int(v) for v in entry["file_path"].split("/")[-1].split("_"))
        assert entry["file_path"].startswith("./train/")
        image = iio.imread(release / "render" / (entry["file_path"][2:] + ".png"))
        height, width = image.shape[:2]
        focal = 0.5 * height / np.tan(0.5 * meta["camera_angle_x"])  # camera_angle_x is the vertical fov
        ours = episode.camera(f"train_{number}", frame - 1)
        np.testing.assert_allclose(ours.intrinsics, [[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
        c2w_opencv = np.array(entry["transform_matrix"]) @ np.diag([1, -1, -1, 1])  # OpenGL -> OpenCV axes
        np.testing.assert_allclose(np.linalg.inv(c2w_opencv), ours.world_to_camera, atol=1e-12)
        assert entry["time"] == pytest.approx((frame - 1) / (len(episode) - 1))


def test_particles_and_point_cloud(episode, release):
    entries = json.loads((release / "particles/jelly_1/particles_frame_0002.json").read_text())
    rows = np.flatnonzero(episode.body_id == episode.body_names.index("jelly_1"))
    assert [e["id"] for e in entries] == rows.tolist()  # ids are canonical particle indices
    np.testing.assert_array_equal(np.array([e["position"] for e in entries], np.float32), episode.positions(1)[rows])
    names, vertices = _ply(release / "point_cloud.ply")
    assert names == ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"]
    assert len(vertices) == episode.n_particles
    np.testing.assert_array_equal(vertices["x"], episode.positions(0)[:, 0])
    assert vertices["red"].max() > vertices["red"].min()  # coloured, not a constant


def test_export_import_round_trip(episode, release, tmp_path):
    """Everything the export wrote comes back, field by field."""
    imported = Episode(import_release(release, tmp_path / "imported.h5"))
    assert validate(imported.path).ok, validate(imported.path).summary()
    assert imported.source == "physgaia_release" and imported.scene == episode.scene and imported.seed == episode.seed
    assert imported.quality == episode.quality and imported.fps_hz == episode.fps_hz
    assert imported.parameters == episode.parameters and imported.material_info == episode.material_info
    assert imported.solver_settings == episode.solver_settings and imported.action_labels == episode.action_labels
    assert imported.attributes["description"] == episode.attributes["description"]
    assert imported.metadata["recorder"] == episode.metadata["recorder"]
    assert imported.body_names == episode.body_names and "ground" in imported.body_names  # the collider is back
    assert imported.material_names == episode.material_names
    for name in episode.body_names:
        ours, theirs = episode.body(name), imported.body(name)
        assert theirs.keys() == ours.keys(), name
        for key, value in ours.items():
            np.testing.assert_array_equal(theirs[key], value, err_msg=f"{name}@{key}")
        mesh, back = episode.mesh(name), imported.mesh(name)
        assert (mesh is None) == (back is None), name
        if mesh is not None:
            np.testing.assert_array_equal(back[0], mesh[0])
            np.testing.assert_array_equal(back[1], mesh[1])
    assert imported.body("ground")["kind"] == "collider"
    for field in ("particle_ids", "body_id", "material_id", "particle_color", "particle_counts", "time_s", "frame_indices"):
        np.testing.assert_array_equal(getattr(imported, field), getattr(episode, field), err_msg=field)
    assert (imported.material_id >= 0).all()
    np.testing.assert_array_equal(imported.positions(), episode.positions())
    np.testing.assert_array_equal(imported.velocities(), episode.velocities())
    np.testing.assert_array_equal(imported.actions, episode.actions)
    assert imported.telemetry.keys() == episode.telemetry.keys()
    for key, values in episode.telemetry.items():
        np.testing.assert_array_equal(imported.telemetry[key], values, err_msg=key)
    assert imported.camera_names == episode.image_cameras("rgb")
    for kind in ("rgb", "depth", "mask"):
        assert imported.image_cameras(kind) == episode.image_cameras(kind), kind
    for frame in range(len(episode)):
        for name in imported.camera_names:
            for kind in ("rgb", "depth", "mask"):
                np.testing.assert_array_equal(imported.image(kind, name, frame), episode.image(kind, name, frame))
            ours, theirs = episode.camera(name, frame), imported.camera(name, frame)
            np.testing.assert_allclose(theirs.world_to_camera, ours.world_to_camera, atol=1e-12)
            np.testing.assert_allclose(theirs.intrinsics, ours.intrinsics, rtol=1e-12)
    assert imported.metadata["release"]["written_by_physgaia_env"] and imported.metadata["release"]["absent"] == []


def _write_release(folder, counts_by_object, n_frames=3, size=(8, 6)):
    """A minimal hand-made release folder: cameras 0 (train), 1 and 2 (test), particles per object."""
    width, height = size
    for split, cameras in (("train", (0,)), ("test", (1, 2))):
        (folder / "render" / split).mkdir(parents=True)
        frames = []
        for camera in cameras:
            for frame in range(1, n_frames + 1):
                iio.imwrite(folder / "render" / split / f"{camera}_{frame:03d}.png", np.full((height, width, 4), 40 * frame, np.uint8))
                pose = np.eye(4)
                pose[:3, 3] = (camera, 1.0, 4.0)
                frames.append({"file_path": f"./{split}/{camera}_{frame:03d}", "rotation": 0.0, "time": 0.0, "transform_matrix": pose.tolist()})
        name = "camera_info_train_mono.json" if split == "train" else "camera_info_test.json"
        (folder / name).write_text(json.dumps({"camera_angle_x": 0.7, "frames": frames}))
    for obj, counts in counts_by_object.items():
        (folder / "particles" / obj).mkdir(parents=True)
        for frame, count in enumerate(counts, start=1):
            points = [{"id": i, "position": [float(i), float(frame), 0.0]} for i in range(count)]
            (folder / "particles" / obj / f"particles_frame_{frame:04d}.json").write_text(json.dumps(points))


def test_import_real_layout_with_emitted_smoke_tracers(tmp_path):
    folder = tmp_path / "smoke_box"
    _write_release(folder, {"smoke": (2, 4, 6), "box": (3, 3, 3)})
    episode = Episode(import_release(folder, tmp_path / "smoke_box.h5"))
    assert validate(episode.path).ok, validate(episode.path).summary()
    assert episode.scene == "smoke_box" and episode.parameters == {} and episode.fps_hz == 24.0 and episode.quality == "release"
    assert episode.body_names == ("box", "smoke") and episode.camera_names == ("train_0", "test_1", "test_2")
    absent = episode.metadata["release"]["absent"]
    for what in ("physical parameters", "particle velocities", "mask images", "material names (material_id is -1)", "colliders"):
        assert what in absent
    assert not episode.has_velocities and episode.image_kinds == ("rgb",) and (episode.material_id == -1).all()
    np.testing.assert_array_equal(episode.particle_counts, (5, 7, 9))
    np.testing.assert_array_equal(episode.body_id, [0, 0, 0, 1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(episode.particle_ids, [0, 1, 2, 0, 1, 2, 3, 4, 5])
    last = episode.positions(2)
    np.testing.assert_array_equal(last[:, 0], [0, 1, 2, 0, 1, 2, 3, 4, 5])
    assert episode.positions(0).shape == (5, 3) and np.isnan(episode.positions()[0, 5:]).all()
    assert episode.rgb("test_2", 1).shape == (6, 8, 3) and episode.rgb("test_2", 1)[0, 0, 0] == 80  # alpha dropped
    camera = episode.camera("test_1", 0)
    assert camera.fov_y_rad == pytest.approx(0.7) and np.allclose(camera.position, (1.0, 1.0, 4.0))


def test_conversion_errors_are_clear(tmp_path, episode):
    with pytest.raises(ReleaseFormatError, match="not a PhysGaia release scene folder"):
        import_release(tmp_path, tmp_path / "x.h5")
    folder = tmp_path / "incomplete"
    _write_release(folder, {"smoke": (1, 1, 1)})
    (folder / "particles/smoke/particles_frame_0002.json").unlink()
    with pytest.raises(ReleaseFormatError, match="missing particle file"):
        import_release(folder, tmp_path / "x.h5")
    assert not (tmp_path / "x.h5").exists()
    (tmp_path / "occupied").mkdir()
    (tmp_path / "occupied" / "file").write_text("x")
    with pytest.raises(FileExistsError, match="overwrite"):
        export_release(episode, tmp_path / "occupied")


def test_export_needs_the_mono_and_test_cameras(tmp_path):
    header = EpisodeHeader(scene="OneCamera", source="simulation", seed=0, quality="draft", fps_hz=24.0, body_names=("blob",))
    camera = Camera.from_look_at("train_0", (0.0, 1.0, 3.0), (0.0, 0.0, 0.0), 40.0, 8, 6)
    with EpisodeWriter(tmp_path / "one_camera.h5", header) as writer:
        writer.add_frame(FrameData(0, 0.0, {"train_0": camera}, {"rgb": {"train_0": np.zeros((6, 8, 3), np.uint8)}},
                                   np.zeros((1, 3)), np.zeros(1), np.zeros(1)))
    with pytest.raises(ReleaseFormatError, match="test_1"):
        export_release(writer.path, tmp_path / "release")
    assert not (tmp_path / "release").exists()


# ------------------------------------------------------------------------------ overwriting deletes only our own files
def test_overwrite_never_deletes_a_folder_holding_the_input_or_foreign_files(episode, release, tmp_path, capsys):
    import shutil

    from physgaia_env.data.cli import main

    folder = tmp_path / "data"
    folder.mkdir()
    source = folder / "ep.h5"
    shutil.copy(episode.path, source)
    shutil.copy(episode.path, folder / "other.h5")
    (folder / "notes.txt").write_text("my notes")
    before = sorted(p.name for p in folder.iterdir())
    assert main(["export", str(source), str(folder), "--overwrite"]) == 1  # the audit's case: DIR holds its own source
    assert "holds the episode being exported" in capsys.readouterr().err
    assert main(["export", str(source), str(tmp_path), "--overwrite"]) == 1  # an ancestor of the source, too
    assert sorted(p.name for p in folder.iterdir()) == before and (folder / "notes.txt").read_text() == "my notes"

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert main(["export", str(source), str(foreign), "--overwrite"]) == 1
    assert "was not written by physgaia export" in capsys.readouterr().err and (foreign / "notes.txt").exists()

    ours = tmp_path / "ours"
    shutil.copytree(release, ours)
    assert main(["export", str(source), str(ours), "--overwrite"]) == 0  # an export of ours is replaced
    (ours / "render" / "notes.txt").write_text("added later")
    assert main(["export", str(source), str(ours), "--overwrite"]) == 1
    assert "render/notes.txt" in capsys.readouterr().err and (ours / "render" / "notes.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


# ------------------------------------------------------------------------------ malformed input: messages, not tracebacks
def _malformed(tmp_path):
    """Release folders each broken in one way, and the file the message must name."""
    cases = {}

    def case(name, damage):
        folder = tmp_path / name
        _write_release(folder, {"smoke": (2, 2, 2)})
        cases[name] = (folder, damage(folder))

    def bad_json(folder):
        (folder / "camera_info_test.json").write_text("{not json")
        return folder / "camera_info_test.json"

    def no_transform(folder):
        meta = json.loads((folder / "camera_info_test.json").read_text())
        del meta["frames"][1]["transform_matrix"]
        (folder / "camera_info_test.json").write_text(json.dumps(meta))
        return folder / "camera_info_test.json"

    def short_matrix(folder):
        meta = json.loads((folder / "camera_info_test.json").read_text())
        meta["frames"][0]["transform_matrix"] = [[1, 0, 0], [0, 1, 0]]
        (folder / "camera_info_test.json").write_text(json.dumps(meta))
        return folder / "camera_info_test.json"

    def bad_particles(folder):
        path = folder / "particles/smoke/particles_frame_0002.json"
        path.write_text(json.dumps([{"id": 0, "pos": [0, 0, 0]}]))
        return path

    def particle_text(folder):
        path = folder / "particles/smoke/particles_frame_0001.json"
        path.write_text("[{")
        return path

    def bad_sidecar(folder):
        (folder / "physgaia_env.json").write_text("[1, 2")
        return folder / "physgaia_env.json"

    def bad_png(folder):
        path = folder / "render/test/1_002.png"
        path.write_bytes(b"\x89PNG not really")
        return path

    for damage in (bad_json, no_transform, short_matrix, bad_particles, particle_text, bad_sidecar, bad_png):
        case(damage.__name__, damage)
    return cases


def test_malformed_release_folders_are_named_errors(tmp_path, capsys):
    from physgaia_env.data.cli import main

    for name, (folder, culprit) in _malformed(tmp_path).items():
        with pytest.raises(ReleaseFormatError, match=re.escape(str(culprit))):
            import_release(folder, tmp_path / f"{name}.h5")
        assert main(["import", str(folder), str(tmp_path / f"{name}.h5")]) == 1, name
        assert str(culprit) in capsys.readouterr().err, name
        assert not (tmp_path / f"{name}.h5").exists()


def test_export_of_damaged_episodes_names_the_file(episode, tmp_path, capsys):
    import shutil

    import h5py

    from physgaia_env.data.cli import main

    def remove(name):
        def damage(f):
            del f[name]
        return damage

    def shift(f):
        f["particles/positions"][1] += np.float32(0.1)

    def edit(f):
        f.attrs["seed"] = 5

    damages = {"positions": remove("particles/positions"), "rgb": remove("images/rgb/train_0"), "count": remove("particles/count"),
               "cameras": remove("cameras/test_2"), "shifted": shift, "seed": edit, "ids": remove("particles/id")}
    for name, damage in damages.items():
        broken = tmp_path / f"{name}.h5"
        shutil.copy(episode.path, broken)
        with h5py.File(broken, "r+") as f:
            damage(f)
        assert main(["export", str(broken), str(tmp_path / f"out_{name}")]) == 1, name
        assert str(broken) in capsys.readouterr().err, name
        assert not (tmp_path / f"out_{name}").exists()
    broken = tmp_path / "chunk.h5"
    shutil.copy(episode.path, broken)
    with h5py.File(broken) as f:
        info = f["images/rgb/test_1"].id.get_chunk_info(1)
    with open(broken, "r+b") as handle:
        handle.seek(info.byte_offset)
        handle.write(b"\0" * info.size)
    assert main(["export", str(broken), str(tmp_path / "out_chunk")]) == 1
    assert str(broken) in capsys.readouterr().err
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(episode.path.read_bytes()[:4000])
    assert main(["export", str(truncated), str(tmp_path / "out_truncated")]) == 1
    assert str(truncated) in capsys.readouterr().err
