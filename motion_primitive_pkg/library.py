"""The primitive library on disk: versioned files holding the learned HMMs.

File format (``FORMAT``, version ``FORMAT_VERSION``)
----------------------------------------------------
One NumPy ``.npz`` archive per library (written atomically):

- ``header``: a JSON string with ``format``, ``format_version``, ``robot`` (name, URDF
  file name, number of joints), ``created`` (UTC ISO 8601), ``created_by``, and
  ``primitives``: one entry per primitive, in order, with its ``name``, ``description``,
  ``joint_names`` (the d output dimensions, rad), ``frame_rate`` (frames/s),
  ``source_clips``, ``hmm`` (the HMM's hyper-parameters: ``n_states``,
  ``covariance_type``, ``min_covar``, ...) and ``meta`` (mode, retargeting residuals).
- ``p<k>.startprob`` (m,), ``p<k>.transmat`` (m, m), ``p<k>.means`` (m, d, rad) and
  ``p<k>.covars`` ((m, d) diagonal or (m, d, d) full, rad^2) of primitive k.

:func:`load_library` checks all of it (every archive entry readable, its zip CRC intact;
the header a JSON object with fields of the right JSON types; format name and version,
shapes against ``n_states`` and the joint names, stochastic rows, positive covariances,
finite values, unique joint names, the HMM's hyper-parameters, optionally the joint names
of the robot) and raises :class:`LibraryFormatError` naming the file and what is wrong.

The embedded default library (:func:`default_library`) is learned on first use from the
bundled real demonstrations (:mod:`.demonstrations`) and cached under
``primitive_wbc.robot.cache_dir() / "library"``.

Pure numpy: no rclpy import.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import logging
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from primitive_wbc import robot

logger = logging.getLogger(__name__)

FORMAT = "primitive_wbc.primitive_library"
FORMAT_VERSION = 1
ROBOT_NAME = "unitree_g1_29dof_rev_1_0"
_ARRAYS = ("startprob", "transmat", "means", "covars")

#: HMM settings of the default library: the paper's 30 nodes; diagonal covariances (the
#: synthesis splits per joint channel); a variance floor of (0.03 rad)^2 so that joints a
#: demonstration set barely moves keep a usable spread.
DEFAULT_HMM: dict[str, Any] = {
    "n_states": 30,
    "covariance_type": "diag",
    "min_covar": 1e-3,
    "n_iter": 50,
    "tol": 1e-2,
}


class LibraryFormatError(ValueError):
    """A primitive library file is malformed, of another version, or inconsistent."""


@dataclass
class Primitive:
    """One motion primitive: a left-to-right HMM over joint-angle vectors.

    Attributes
    ----------
    name : str
    hmm : LeftToRightHMM
        With ``startprob_`` (m,), ``transmat_`` (m, m), ``means_`` (m, d) rad,
        ``covars_`` (m, d) or (m, d, d) rad^2.
    joint_names : list of str
        The d output dimensions (joint angles, rad).
    frame_rate : float
        Frames/s of the demonstrations (and of synthesized motions).
    source_clips : list of str
        The demonstrations it was learned from.
    description : str
    meta : dict
        Free-form provenance (JSON-serialisable).
    """

    name: str
    hmm: Any
    joint_names: list[str]
    frame_rate: float
    source_clips: list[str] = field(default_factory=list)
    description: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return int(np.asarray(self.hmm.means_).shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)


@dataclass
class PrimitiveLibrary:
    """A named set of :class:`Primitive` for one robot."""

    primitives: dict[str, Primitive] = field(default_factory=dict)
    robot: dict = field(default_factory=lambda: _robot_info())
    created: str = ""
    meta: dict = field(default_factory=dict)

    def add(self, primitive: Primitive) -> None:
        if primitive.name in self.primitives:
            raise ValueError(f"primitive {primitive.name!r} is already in the library")
        _validate_primitive(
            primitive.name,
            _hmm_arrays(primitive.hmm),
            _hmm_params(primitive.hmm),
            primitive.joint_names,
            primitive.frame_rate,
        )
        self.primitives[primitive.name] = primitive

    def names(self) -> list[str]:
        return list(self.primitives)

    def __getitem__(self, name: str) -> Primitive:
        try:
            return self.primitives[name]
        except KeyError:
            raise KeyError(f"unknown primitive {name!r}; known: {self.names()}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.primitives

    def __len__(self) -> int:
        return len(self.primitives)

    def save(self, path: str | os.PathLike) -> Path:
        return save_library(self, path)


def _robot_info() -> dict:
    return {"name": ROBOT_NAME, "urdf": Path(robot._G1_RELATIVE).name, "n_joints": 29}


def _hmm_arrays(hmm: Any) -> dict[str, np.ndarray]:
    return {k: np.asarray(getattr(hmm, f"{k}_"), dtype=float) for k in _ARRAYS}


def _hmm_params(hmm: Any) -> dict[str, Any]:
    """JSON-serialisable hyper-parameters of an HMM (its ``to_dict`` minus the arrays)."""
    if hasattr(hmm, "to_dict"):
        raw = hmm.to_dict()
    else:
        raw = {
            k: getattr(hmm, k)
            for k in ("n_states", "covariance_type", "min_covar")
            if hasattr(hmm, k)
        }
    out = {}
    for k, v in raw.items():
        if k in _ARRAYS or isinstance(v, np.ndarray):
            continue
        out[k] = v.item() if isinstance(v, np.generic) else v
    out.setdefault("n_states", int(np.asarray(hmm.means_).shape[0]))
    out.setdefault("covariance_type", "diag" if np.asarray(hmm.covars_).ndim == 2 else "full")
    return out


def _fail(where: str, msg: str) -> NoReturn:
    raise LibraryFormatError(f"{where}: {msg}")


_JSON_TYPES = {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}


def _json_type(value: Any) -> str:
    """The JSON name of a decoded value's type ("array", "number", ...)."""
    return _JSON_TYPES.get(type(value), "number" if isinstance(value, int | float) else "value")


def _field(where: str, obj: dict, key: str, kind: type, default: Any) -> Any:
    """``obj[key]`` if it is a ``kind`` (``default`` if absent); a format error otherwise."""
    value = obj.get(key, default)
    if value is not default and not isinstance(value, kind):
        _fail(where, f"{key!r} is a JSON {_json_type(value)}, expected a JSON {_json_type(kind())}")
    return value


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    """Every entry of the ``.npz`` at ``path``, read now: a damaged archive is a format error.

    ``np.load`` reads an archive's members lazily, and a flipped byte shows only when its
    member is read (zip CRC mismatch, a broken ``.npy`` header, a pickled object array).
    """
    where = str(path)
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a format error
        raise LibraryFormatError(f"{where}: not a readable .npz archive ({exc})") from exc
    if not isinstance(z, np.lib.npyio.NpzFile):
        _fail(where, "a single .npy array, not an .npz archive")
    data = {}
    with z:
        for key in z.files:
            try:
                data[key] = z[key]
            except Exception as exc:  # noqa: BLE001 - bad CRC, truncated member, pickle...
                raise LibraryFormatError(
                    f"{where}: damaged archive, entry {key!r} unreadable "
                    f"({type(exc).__name__}: {exc})"
                ) from exc
    return data


def _validate_primitive(
    where: str,
    arrays: dict[str, np.ndarray],
    params: dict[str, Any],
    joint_names: list[str],
    frame_rate: float,
) -> None:
    m = params.get("n_states")
    if not isinstance(m, int) or m < 1:
        _fail(where, f"n_states must be a positive integer, got {m!r}")
    names = list(joint_names)
    if not names or not all(isinstance(n, str) and n for n in names):
        _fail(where, "joint_names must be a non-empty list of names")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        _fail(where, f"duplicate joint names {dup}")
    d = len(names)
    if not (isinstance(frame_rate, int | float) and np.isfinite(frame_rate) and frame_rate > 0):
        _fail(where, f"frame_rate must be a positive number (frames/s), got {frame_rate!r}")
    ct = params.get("covariance_type")
    expected = {
        "startprob": (m,),
        "transmat": (m, m),
        "means": (m, d),
        "covars": (m, d) if ct == "diag" else (m, d, d),
    }
    if ct not in ("diag", "full"):
        _fail(where, f"covariance_type must be 'diag' or 'full', got {ct!r}")
    for key, shape in expected.items():
        if key not in arrays:
            _fail(where, f"missing array {key!r}")
        a = arrays[key]
        if a.shape != shape:
            _fail(
                where,
                f"{key} has shape {a.shape}, expected {shape} (n_states={m}, {d} joint names, "
                f"covariance_type={ct!r})",
            )
        if not np.all(np.isfinite(a)):
            _fail(where, f"{key} has non-finite values")
    for key in ("startprob", "transmat"):
        a = arrays[key]
        if np.any(a < 0) or not np.allclose(a.sum(axis=-1), 1.0, atol=1e-6):
            _fail(where, f"{key} rows must be probabilities summing to 1")
    c = arrays["covars"]
    if ct == "diag":
        if np.any(c <= 0):
            _fail(where, "diagonal covariances must be > 0")
    else:
        if not np.allclose(c, np.swapaxes(c, 1, 2), atol=1e-10):
            _fail(where, "full covariances must be symmetric")
        if np.any(np.linalg.eigvalsh(c) <= 0):
            _fail(where, "full covariances must be positive definite")


def _default_hmm_factory(params: dict[str, Any], arrays: dict[str, np.ndarray]) -> Any:
    from .hmm import LeftToRightHMM

    return LeftToRightHMM.from_dict({**params, **arrays})


def save_library(library: PrimitiveLibrary, path: str | os.PathLike) -> Path:
    """Write a library to ``path`` (``.npz``; atomic replace). Returns the path."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"library files end in .npz, got {path}")
    entries, arrays = [], {}
    for k, (name, p) in enumerate(library.primitives.items()):
        a, params = _hmm_arrays(p.hmm), _hmm_params(p.hmm)
        _validate_primitive(f"primitive {name!r}", a, params, p.joint_names, p.frame_rate)
        entries.append(
            {
                "name": name,
                "description": p.description,
                "joint_names": list(p.joint_names),
                "frame_rate": float(p.frame_rate),
                "source_clips": list(p.source_clips),
                "hmm": params,
                "meta": p.meta,
            }
        )
        arrays.update({f"p{k}.{key}": v for key, v in a.items()})
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "robot": library.robot,
        "created": library.created
        or datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "created_by": "motion_primitive_pkg.library",
        "meta": library.meta,
        "primitives": entries,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}.npz")
    with open(tmp, "wb") as fh:
        np.savez(fh, header=np.array(json.dumps(header)), **arrays)
    tmp.replace(path)
    return path


def load_library(
    path: str | os.PathLike,
    expected_joint_names: Iterable[str] | None = None,
    hmm_factory: Callable[[dict[str, Any], dict[str, np.ndarray]], Any] | None = None,
) -> PrimitiveLibrary:
    """Read and validate a library file.

    Parameters
    ----------
    path : path-like
        A ``.npz`` written by :func:`save_library`.
    expected_joint_names : iterable of str, optional
        If given, every primitive's joint names must be among these (e.g. the robot's).
    hmm_factory : callable, optional
        ``(hyper-parameters, arrays) -> HMM``; default
        ``LeftToRightHMM.from_dict`` of :mod:`.hmm`.

    Raises
    ------
    FileNotFoundError
        No such file.
    LibraryFormatError
        Not a library file, another format version, or inconsistent contents.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"primitive library not found: {path}")
    where = str(path)
    data = _read_archive(path)
    if "header" not in data:
        _fail(where, "no 'header' entry: not a primitive library")
    try:
        header = json.loads(str(data["header"]))
    except (json.JSONDecodeError, ValueError) as exc:
        raise LibraryFormatError(f"{where}: header is not valid JSON ({exc})") from exc
    if not isinstance(header, dict):
        _fail(where, f"header is a JSON {_json_type(header)}, expected an object")
    if header.get("format") != FORMAT:
        _fail(where, f"format is {header.get('format')!r}, expected {FORMAT!r}")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        _fail(
            where,
            f"format_version {version!r} is not supported (this code reads version "
            f"{FORMAT_VERSION}); rebuild the library",
        )
    entries = header.get("primitives")
    if not isinstance(entries, list):
        _fail(where, "header has no 'primitives' list")
    allowed = set(expected_joint_names) if expected_joint_names is not None else None
    factory = hmm_factory or _default_hmm_factory
    lib = PrimitiveLibrary(
        robot=_field(where, header, "robot", dict, {}),
        created=str(header.get("created", "")),
        meta=_field(where, header, "meta", dict, {}),
    )
    for k, e in enumerate(entries):
        if not isinstance(e, dict):
            _fail(where, f"primitive {k} is a JSON {_json_type(e)}, expected an object")
        name = e.get("name")
        if not isinstance(name, str) or not name:
            _fail(where, f"primitive {k} has no name")
        pw = f"{where}: primitive {name!r}"
        if name in lib.primitives:
            _fail(pw, "duplicate primitive name")
        missing = {f"p{k}.{key}" for key in _ARRAYS} - set(data)
        if missing:
            _fail(pw, f"missing arrays {sorted(missing)}")
        arrays = {}
        for key in _ARRAYS:
            try:
                arrays[key] = np.asarray(data[f"p{k}.{key}"], dtype=float)
            except (TypeError, ValueError) as exc:
                raise LibraryFormatError(f"{pw}: {key} is not numeric ({exc})") from exc
        params = _field(pw, e, "hmm", dict, None)
        if params is None:
            _fail(pw, "no 'hmm' object (the HMM's hyper-parameters)")
        names = _field(pw, e, "joint_names", list, [])
        _validate_primitive(pw, arrays, params, names, e.get("frame_rate"))
        if allowed is not None and not set(names) <= allowed:
            _fail(pw, f"joint names not on the robot: {sorted(set(names) - allowed)}")
        try:
            hmm = factory(params, arrays)
        except KeyError as exc:
            raise LibraryFormatError(f"{pw}: hmm has no field {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise LibraryFormatError(f"{pw}: hmm: {exc}") from exc
        lib.primitives[name] = Primitive(
            name=name,
            hmm=hmm,
            joint_names=names,
            frame_rate=float(e["frame_rate"]),
            source_clips=[str(c) for c in _field(pw, e, "source_clips", list, [])],
            description=str(e.get("description", "")),
            meta=_field(pw, e, "meta", dict, {}),
        )
    return lib


def learn_primitive(
    name: str,
    trajectories: list[np.ndarray],
    joint_names: list[str],
    frame_rate: float,
    source_clips: list[str] | None = None,
    description: str = "",
    hmm_params: dict[str, Any] | None = None,
    hmm_class: Any = None,
    meta: dict | None = None,
) -> Primitive:
    """Learn a :class:`Primitive` from several demonstrations by Baum-Welch.

    Parameters
    ----------
    trajectories : list of ndarray, shape (T_k, d)
        Joint angles (rad), ``joint_names`` order, at ``frame_rate`` frames/s.
    hmm_params : dict, optional
        Constructor arguments of the HMM (default :data:`DEFAULT_HMM`).
    hmm_class : type, optional
        Default ``motion_primitive_pkg.hmm.LeftToRightHMM``.
    """
    if len(trajectories) < 2:
        raise ValueError(
            f"{name}: learning needs several demonstrations (got {len(trajectories)}): "
            "from one, the variances collapse"
        )
    d = len(joint_names)
    for k, x in enumerate(trajectories):
        if x.ndim != 2 or x.shape[1] != d or not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: demonstration {k} must be finite (T, {d}), got {x.shape}")
    if hmm_class is None:
        from .hmm import LeftToRightHMM as hmm_class
    params = {**DEFAULT_HMM, **(hmm_params or {})}
    X = np.concatenate(trajectories)
    lengths = [len(x) for x in trajectories]
    hmm = hmm_class(**params).fit(X, lengths)
    return Primitive(
        name=name,
        hmm=hmm,
        joint_names=list(joint_names),
        frame_rate=float(frame_rate),
        source_clips=list(source_clips or []),
        description=description,
        meta={**(meta or {}), "n_demonstrations": len(trajectories), "lengths": lengths},
    )


def build_default_library(names: Iterable[str] | None = None) -> PrimitiveLibrary:
    """Learn the default primitives (those available on this install) from real mocap."""
    from . import demonstrations as demos

    lib = PrimitiveLibrary(meta={"data_version": demos.DATA_VERSION, "hmm": DEFAULT_HMM})
    for name in names or demos.available_primitives():
        ds = demos.demonstration_set(name)
        lib.add(
            learn_primitive(
                name,
                ds.trajectories,
                ds.joint_names,
                ds.fps,
                source_clips=ds.clips,
                description=demos.PRIMITIVES[name],
                meta={
                    "mode": ds.meta.get("mode"),
                    "source": ds.meta.get("source"),
                    "retarget_residual_mean_m": float(np.mean(ds.residual_mean_m)),
                    "retarget_residual_max_m": float(np.max(ds.residual_max_m)),
                },
            )
        )
    return lib


def default_library_path() -> Path:
    """Cache file of the default library (depends on the data, format and HMM settings)."""
    from . import demonstrations as demos

    key = json.dumps(
        {
            "format": FORMAT_VERSION,
            "data": demos.DATA_VERSION,
            "hmm": DEFAULT_HMM,
            "primitives": demos.available_primitives(),
        },
        sort_keys=True,
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:10]
    return robot.cache_dir() / "library" / f"default_v{FORMAT_VERSION}_{digest}.npz"


def default_library(cache: bool = True) -> PrimitiveLibrary:
    """The embedded default library: learned from the bundled data on first use, cached.

    Holds ``touch_right_hand``, ``reach_left_hand`` (both need holosoma-retargeting) and
    ``walk``; see :mod:`.demonstrations`.
    """
    path = default_library_path()
    if cache and path.is_file():
        try:
            return load_library(path)
        except LibraryFormatError as exc:
            logger.warning("rebuilding the default library: %s", exc)
    lib = build_default_library()
    if cache:
        save_library(lib, path)
        logger.info("default primitive library cached at %s", path)
    return lib
