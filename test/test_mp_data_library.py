"""The primitive library on disk (motion_primitive_pkg.library) and the default data."""

import json
import time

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
