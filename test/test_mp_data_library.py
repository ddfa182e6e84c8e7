"""The primitive library on disk (motion_primitive_pkg.library) and the default data."""

import json
import os
import struct
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

from motion_primitive_pkg import demonstrations, library, mocap
from motion_primitive_pkg.hmm import LeftToRightHMM
from primitive_wbc import robot

NAMES = ["j0", "j1", "j2"]


def _demos(seed: int, n: int = 4) -> list[np.ndarray]:
    """Noisy ramps (T, 3), rad: a toy left-to-right motion."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = int(rng.integers(40, 60))
        s = np.linspace(0.0, 1.0, T)[:, None]
        out.append(s * np.array([1.0, -0.5, 0.2]) + 0.02 * rng.standard_normal((T, 3)))
    return out


@pytest.fixture
def lib():
    lib = library.PrimitiveLibrary()
    for k, ct in enumerate(("diag", "full")):
        lib.add(
            library.learn_primitive(
                f"toy_{ct}",
                _demos(k),
                NAMES,
                100.0,
                source_clips=[f"toy/{i}" for i in range(4)],
                description="toy ramp",
                hmm_params={"n_states": 5, "covariance_type": ct, "n_iter": 10},
            )
        )
    return lib


def _rewrite(path, edit_header=None, edit_arrays=None):
    """Load a library file, edit its header dict / arrays dict, write it back."""
    with np.load(path) as z:
        header = json.loads(str(z["header"]))
        arrays = {k: z[k] for k in z.files if k != "header"}
    if edit_header:
        edit_header(header)
    if edit_arrays:
        edit_arrays(arrays)
    np.savez(path, header=np.array(json.dumps(header)), **arrays)


def test_round_trip(lib, tmp_path):
    path = lib.save(tmp_path / "lib.npz")
    back = library.load_library(path)
    assert back.names() == ["toy_diag", "toy_full"]
    assert back.robot["name"] == library.ROBOT_NAME
    x = _demos(7, 1)[0]
    for name in lib.names():
        a, b = lib[name], back[name]
        assert isinstance(b.hmm, LeftToRightHMM)
        for key in ("startprob_", "transmat_", "means_", "covars_"):
            np.testing.assert_array_equal(getattr(a.hmm, key), getattr(b.hmm, key))
        assert b.joint_names == NAMES and b.frame_rate == 100.0
        assert b.source_clips == a.source_clips and b.description == "toy ramp"
        assert b.hmm.covariance_type == a.hmm.covariance_type
        assert b.hmm.score(x) == pytest.approx(a.hmm.score(x), rel=1e-12)
    with np.load(path) as z:
        header = json.loads(str(z["header"]))
    assert header["format"] == library.FORMAT
    assert header["format_version"] == library.FORMAT_VERSION
    assert header["primitives"][0]["hmm"]["n_states"] == 5


@pytest.mark.parametrize(
    ("edit_header", "edit_arrays", "match"),
    [
        (lambda h: h.update(format_version=99), None, "format_version 99 is not supported"),
        (lambda h: h.update(format="something.else"), None, "format is 'something.else'"),
        (lambda h: h.pop("primitives"), None, "no 'primitives' list"),
        (lambda h: h["primitives"][0]["joint_names"].pop(), None, r"means has shape \(5, 3\)"),
        (lambda h: h["primitives"][0].update(joint_names=["a", "a", "b"]), None, "duplicate"),
        (lambda h: h["primitives"][0]["hmm"].update(n_states=4), None, "startprob has shape"),
        (
            lambda h: h["primitives"][1]["hmm"].update(covariance_type="diag"),
            None,
            r"covars has shape \(5, 3, 3\)",
        ),
        (lambda h: h["primitives"][0].update(frame_rate=0.0), None, "frame_rate"),
        (None, lambda a: a.pop("p1.means"), "missing arrays"),
        (None, lambda a: a.update({"p0.transmat": 2.0 * a["p0.transmat"]}), "summing to 1"),
        (None, lambda a: a.update({"p0.covars": -a["p0.covars"]}), "must be > 0"),
        (
            None,
            lambda a: a.update({"p1.covars": a["p1.covars"] - 10.0 * np.eye(3)}),
            "positive definite",
        ),
        (None, lambda a: a.update({"p0.means": np.full_like(a["p0.means"], np.nan)}), "non-finite"),
    ],
)
def test_bad_files_are_refused(lib, tmp_path, edit_header, edit_arrays, match):
    path = lib.save(tmp_path / "lib.npz")
    _rewrite(path, edit_header, edit_arrays)
    with pytest.raises(library.LibraryFormatError, match=match):
        library.load_library(path)


def test_not_a_library(tmp_path):
    with pytest.raises(FileNotFoundError):
        library.load_library(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip archive")
    with pytest.raises(library.LibraryFormatError, match="not a readable .npz"):
        library.load_library(junk)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(library.LibraryFormatError, match="no 'header'"):
        library.load_library(other)


def _flip_member(path, member: str, n: int = 16) -> None:
    """Invert ``n`` bytes in the middle of a zip member's stored data."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack_from("<HH", raw, info.header_offset + 26)
    start = info.header_offset + 30 + name_len + extra_len + info.compress_size // 2
    raw[start : start + n] = bytes(b ^ 0xFF for b in raw[start : start + n])
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("member", ["header", "p0.means", "p1.covars"])
def test_flipped_bytes_are_a_format_error(lib, tmp_path, member):
    path = lib.save(tmp_path / "lib.npz")
    _flip_member(path, f"{member}.npy")
    with pytest.raises(library.LibraryFormatError) as err:
        library.load_library(path)
    assert str(path) in str(err.value)
    assert f"damaged archive, entry {member!r} unreadable" in str(err.value)


@pytest.mark.parametrize(("text", "kind"), [("[]", "array"), ("5", "number"), ('"x"', "string")])
def test_header_not_an_object(lib, tmp_path, text, kind):
    path = lib.save(tmp_path / "lib.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "header"}
    np.savez(path, header=np.array(text), **arrays)
    with pytest.raises(library.LibraryFormatError) as err:
        library.load_library(path)
    assert str(err.value) == f"{path}: header is a JSON {kind}, expected an object"


def _edit_first(**changes):
    def edit(header):
        for key, value in changes.items():
            if value is None:
                header["primitives"][0].pop(key)
            else:
                header["primitives"][0][key] = value

    return edit


def _edit_hmm(key, value=None):
    def edit(header):
        hmm = header["primitives"][0]["hmm"]
        if value is None:
            hmm.pop(key)
        else:
            hmm[key] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (_edit_first(hmm=None), "no 'hmm' object"),
        (_edit_first(hmm="diag"), "'hmm' is a JSON string, expected a JSON object"),
        (_edit_first(hmm=5), "'hmm' is a JSON number, expected a JSON object"),
        (_edit_first(hmm=[["n_states", 5]]), "'hmm' is a JSON array, expected a JSON object"),
        (_edit_hmm("min_covar"), "hmm has no field 'min_covar'"),
        (_edit_hmm("min_covar", "small"), "min_covar must be a number, got 'small'"),
        (_edit_hmm("min_covar", -1.0), "min_covar must be > 0"),
        (_edit_hmm("n_iter", "x"), "n_iter must be an integer, got 'x'"),
        (_edit_hmm("end_in_last", "yes"), "end_in_last must be true or false, got 'yes'"),
        (_edit_first(joint_names=5), "'joint_names' is a JSON number, expected a JSON array"),
        (_edit_first(source_clips="a"), "'source_clips' is a JSON string, expected a JSON array"),
        (_edit_first(meta=[1]), "'meta' is a JSON array, expected a JSON object"),
    ],
)
def test_bad_primitive_fields_are_named(lib, tmp_path, edit, reason):
    path = lib.save(tmp_path / "lib.npz")
    _rewrite(path, edit)
    with pytest.raises(library.LibraryFormatError) as err:
        library.load_library(path)
    assert str(err.value).startswith(f"{path}: primitive 'toy_diag': ")
    assert reason in str(err.value)


def test_non_numeric_array_is_a_format_error(lib, tmp_path):
    path = lib.save(tmp_path / "lib.npz")
    _rewrite(path, None, lambda a: a.update({"p0.means": np.full(a["p0.means"].shape, "x")}))
    with pytest.raises(library.LibraryFormatError, match="means is not numeric") as err:
        library.load_library(path)
    assert str(path) in str(err.value)


def _g1_library(lib, tmp_path, wrong: str | None = None):
    """``lib`` saved with three of G1's joints (one replaced by ``wrong`` if given)."""
    g1 = robot.joint_names(robot.load_pinocchio_model())
    names = [g1[0], wrong or g1[1], g1[2]]
    path = lib.save(tmp_path / "g1.npz")
    _rewrite(path, lambda h: [p.update(joint_names=names) for p in h["primitives"]])
    return path


def test_server_refuses_a_joint_not_on_the_robot(lib, tmp_path):
    from motion_primitive_pkg.primitive_server_node import load_primitives

    assert set(load_primitives(str(_g1_library(lib, tmp_path)))) == {"toy_diag", "toy_full"}
    path = _g1_library(lib, tmp_path / "bad", wrong="tail_joint")
    with pytest.raises(library.LibraryFormatError) as err:
        load_primitives(str(path))
    assert str(err.value) == f"{path}: primitive 'toy_diag': joint names not on the robot: " + (
        "['tail_joint']"
    )


def test_server_exits_with_a_clear_error_on_a_bad_library(lib, tmp_path):
    from primitive_wbc.ros_env import isolated_ros_env

    path = _g1_library(lib, tmp_path, wrong="tail_joint")
    res = subprocess.run(
        [sys.executable, "-m", "motion_primitive_pkg.primitive_server_node"]
        + ["--ros-args", "-p", f"library:={path}"],
        env=isolated_ros_env(int(os.environ["ROS_DOMAIN_ID"])),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    assert f"primitive_server: {path}: primitive 'toy_diag': joint names not on the robot" in (
        res.stderr
    )


def test_joint_names_checked_against_the_robot(lib, tmp_path):
    path = lib.save(tmp_path / "lib.npz")
    g1 = robot.joint_names(robot.load_pinocchio_model())
    with pytest.raises(library.LibraryFormatError, match="not on the robot"):
        library.load_library(path, expected_joint_names=g1)
    assert len(library.load_library(path, expected_joint_names=NAMES)) == 2


def test_adding_bad_primitives(lib):
    with pytest.raises(ValueError, match="already in the library"):
        lib.add(lib["toy_diag"])
    with pytest.raises(ValueError, match="several demonstrations"):
        library.learn_primitive("one", _demos(0, 1), NAMES, 100.0)


def test_default_library_built_once_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("PRIMITIVE_WBC_CACHE", str(tmp_path))
    t0 = time.perf_counter()
    lib = library.default_library()
    built_s = time.perf_counter() - t0
    assert library.default_library_path().is_file()
    expected = {"walk"} | (
        {"touch_right_hand", "reach_left_hand"} if mocap.holosoma_available() else set()
    )
    assert set(lib.names()) == expected
    g1 = robot.joint_names(robot.load_pinocchio_model())
    for p in lib.primitives.values():
        assert p.joint_names == g1 and p.frame_rate == demonstrations.FPS
        assert p.n_states == library.DEFAULT_HMM["n_states"]
        assert len(p.source_clips) >= 6
    t0 = time.perf_counter()
    again = library.default_library()
    loaded_s = time.perf_counter() - t0
    assert loaded_s < built_s
    np.testing.assert_array_equal(again["walk"].hmm.means_, lib["walk"].hmm.means_)
    # Its own demonstrations score higher under each primitive than the others' do.
    for name in lib.names():
        x = demonstrations.demonstrations(name)[0]
        scores = {m: lib[m].hmm.score(x) / len(x) for m in lib.names()}
        assert max(scores, key=scores.get) == name


def test_demonstrations_api():
    names = demonstrations.joint_names()
    assert len(names) == 29
    walks = demonstrations.demonstrations("walk")
    assert len(walks) == 6
    assert all(w.ndim == 2 and w.shape[1] == 29 for w in walks)
    with pytest.raises(KeyError, match="unknown primitive"):
        demonstrations.demonstrations("fly")


@pytest.mark.skipif(not mocap.holosoma_available(), reason="holosoma-retargeting not installed")
def test_touch_demonstrations():
    ds = demonstrations.demonstration_set("touch_right_hand")
    # 15 rising reaches; the 4 whose retarget passes the hand through the robot's thighs
    # (crawling bouts of climb_seq_4: the human hand starts on the floor) are dropped.
    assert 8 <= len(ds.trajectories) <= 30
    assert all(m["lap_clearance_m"] >= demonstrations.MIN_CLEARANCE for m in ds.meta["clip_meta"])
    assert all(c.startswith("climb_seq_4/") for c in ds.meta["dropped_lap_collision"])
    assert ds.fps == demonstrations.FPS
    assert all(
        x.shape[1] == 29 and len(x) >= library.DEFAULT_HMM["n_states"] for x in ds.trajectories
    )
    assert len(set(ds.clips)) == len(ds.clips)
    assert all(c.startswith("climb_seq_") for c in ds.clips)
