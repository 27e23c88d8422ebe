"""Run folders: the resolved case, ``summary.json`` and ``probes.h5`` (h5py).  Imported by the simulation driver only,
never by the solver."""
import json
import os
from pathlib import Path

import h5py
import numpy as np

from .config import dump_toml
from .geometry import KIND_NAMES


def write_case(run_dir: Path, raw: dict):
    """case.toml, with a copy of every mesh file it names in ``meshes/`` and of its motion file in ``motions/``
    beside it (the run folder reruns alone)."""
    import copy
    import shutil
    raw = copy.deepcopy(raw)
    geo = raw.get("geometry") or {}
    for ob in (geo.get("obstacles") or []) + (geo.get("walls") or []):
        if isinstance(ob, dict) and isinstance(ob.get("mesh"), str):
            src = Path(ob["mesh"])
            if not src.is_absolute():             # already relative to this run folder (a resumed run)
                continue
            (run_dir / "meshes").mkdir(exist_ok=True)
            dst = run_dir / "meshes" / src.name
            if src.resolve() != dst.resolve():
                shutil.copyfile(src, dst)
            ob["mesh"] = f"meshes/{src.name}"
    mo = raw.get("motion")
    if isinstance(mo, dict) and isinstance(mo.get("file"), str) and Path(mo["file"]).is_absolute():
        src = Path(mo["file"])
        (run_dir / "motions").mkdir(exist_ok=True)
        dst = run_dir / "motions" / src.name
        if src.resolve() != dst.resolve():
            shutil.copyfile(src, dst)
        mo["file"] = f"motions/{src.name}"
    (run_dir / "case.toml").write_text(dump_toml(raw))


def write_json_atomic(path: Path, data: dict):
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class ProbeWriter:
    """Appends samples to ``probes.h5``: dataset ``time`` (s) and one dataset per probe, flushed every ``flush_every``
    samples so a killed run keeps what it measured."""

    def __init__(self, path: Path, names, units: dict, flush_every: int = 50, resume_until: float | None = None):
        """``resume_until``: open the existing file and drop every row after that time (resume from a checkpoint),
        so the continued run appends with no gap and no duplicate."""
        self.path = Path(path)
        self.names = list(names)
        self.ds = {}
        if resume_until is not None and self.path.exists():
            self.f = h5py.File(self.path, "a")
            t = self.f["time"][...]
            keep = int(np.searchsorted(t, resume_until + 1e-12, side="right"))
            for n in ["time"] + self.names:
                self.ds[n] = self.f[n]
                self.ds[n].resize((keep,))
            self.f.flush()
        else:
            self.f = h5py.File(self.path, "w")
            for n in ["time"] + self.names:
                d = self.f.create_dataset(n, shape=(0,), maxshape=(None,), dtype="f8", chunks=(1024,))
                d.attrs["units"] = units.get(n, "s" if n == "time" else "")
                self.ds[n] = d
        self.buf = []
        self.flush_every = flush_every

    def append(self, t: float, values):
        self.buf.append([t] + list(values))
        if len(self.buf) >= self.flush_every:
            self.flush()

    def flush(self):
        if not self.buf:
            return
        arr = np.asarray(self.buf, dtype=np.float64)
        for k, n in enumerate(["time"] + self.names):
            d = self.ds[n]
            m = d.shape[0]
            d.resize((m + len(arr),))
            d[m:] = arr[:, k]
        self.buf = []
        self.f.flush()

    def close(self):
        self.flush()
        self.f.close()


def read_probes(path) -> dict:
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f.keys()}


# -- particle snapshots ---------------------------------------------------------------------------------------------
KIND_CODES = {name: code for code, name in KIND_NAMES.items()}


def pad3(a: np.ndarray) -> np.ndarray:
    """(N, 2) (x, z) -> (N, 3) (x, 0, z): 2-D runs are written in the x-z plane, z up, as in 3-D."""
    if a.ndim == 2 and a.shape[1] == 2:
        return np.stack([a[:, 0], np.zeros(len(a), a.dtype), a[:, 1]], axis=1)
    return a


class XdmfFormat:
    """``xdmf``: one HDF5 file per frame, ``snapshots/NNNNNN.h5`` (datasets ``x`` (N, 3) and one per field,
    attributes ``time`` and ``step``), and the index ``snapshots.xdmf`` (a temporal collection of poly-vertex grids;
    a frame written in parts, PartSnapshotWriter, is a spatial collection of one grid per part)."""
    name, ext, index_name = "xdmf", ".h5", "snapshots.xdmf"

    def write_frame(self, tmp: Path, name: str, t: float, step: int, data: dict):
        with h5py.File(tmp, "w") as h:
            h.attrs["time"] = t
            h.attrs["step"] = step
            for f, a in data.items():
                h.create_dataset(f, data=a)

    def frame_time(self, path: Path) -> tuple[float, int]:
        with h5py.File(path, "r") as h:
            return float(h.attrs["time"]), int(h.attrs["step"])

    def read(self, path: Path) -> dict:
        if _is_part(path):          # a frame in parts: all of them, in global order
            stem = path.name.split(".")[0]
            with h5py.File(path, "r") as h:
                n, t = int(h.attrs["parts"]), float(h.attrs["time"])
            parts = []
            for r in range(n):
                with h5py.File(path.with_name(_part_name(stem, r)), "r") as h:
                    parts.append({k: h[k][...] for k in h.keys()})
            order = np.argsort(np.concatenate([p["id"] for p in parts]), kind="stable")
            out = {k: np.concatenate([p[k] for p in parts])[order] for k in parts[0] if k != "id"}
            out["time"] = t
            return out
        with h5py.File(path, "r") as h:
            out = {k: h[k][...] for k in h.keys()}
            out["time"] = float(h.attrs["time"])
            return out

    def index(self, w) -> str:
        grids = []
        for t, _, name, parts in w.frames:
            if parts is None:
                grids.append(self._grid(w, f"t{t!r}", t, name, w.count))
            else:                     # a frame in parts: a spatial collection of one grid per part
                inner = "".join(self._grid(w, f"t{t!r}p{r}", None, _part_name(name, r), n)
                                for r, n in enumerate(parts))
                grids.append(f'   <Grid Name="t{t!r}" GridType="Collection" CollectionType="Spatial">'
                             f'<Time Value="{t!r}"/>' + inner + "</Grid>")
        return ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n <Domain>\n'
                '  <Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n'
                + "\n".join(grids) + "\n  </Grid>\n </Domain>\n</Xdmf>\n")

    @staticmethod
    def _grid(w, gname: str, t, name: str, n: int) -> str:
        """One poly-vertex grid of ``n`` particles from the HDF5 file ``snapshots/name`` (with its time, unless it
        is a part of a frame)."""
        prec = 8 if w.dtype == np.float64 else 4
        attrs = []
        for f in w.fields:
            if f == "v":
                attrs.append(f'<Attribute Name="v" AttributeType="Vector" Center="Node"><DataItem '
                             f'Dimensions="{n} 3" NumberType="Float" Precision="{prec}" Format="HDF">'
                             f'snapshots/{name}:/v</DataItem></Attribute>')
            else:
                nt, pr = ("Int", 4) if f in ("kind", "surface", "active") else ("Float", prec)
                attrs.append(f'<Attribute Name="{f}" AttributeType="Scalar" Center="Node"><DataItem '
                             f'Dimensions="{n}" NumberType="{nt}" Precision="{pr}" Format="HDF">'
                             f'snapshots/{name}:/{f}</DataItem></Attribute>')
        time = f'<Time Value="{t!r}"/>' if t is not None else ""
        return (f'   <Grid Name="{gname}" GridType="Uniform">{time}'
                f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>'
                f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{n} 3" NumberType="Float" '
                f'Precision="{prec}" Format="HDF">snapshots/{name}:/x</DataItem></Geometry>'
                + "".join(attrs) + "</Grid>")


class VtuFormat:
    """``vtu``: ``snapshots/NNNNNN.vtu`` through meshio, a side file ``NNNNNN.vtu.json`` with its time and step (VTU
    has no place for them that meshio writes), and the index ``snapshots.pvd``."""
    name, ext, index_name = "vtu", ".vtu", "snapshots.pvd"

    def write_frame(self, tmp: Path, name: str, t: float, step: int, data: dict):
        import meshio
        n = len(data["x"])
        mesh = meshio.Mesh(data["x"], [("vertex", np.arange(n).reshape(-1, 1))],
                           point_data={f: a for f, a in data.items() if f != "x"})
        meshio.write(tmp, mesh, file_format="vtu")
        (tmp.parent / (name + ".json")).write_text(json.dumps({"time": t, "step": step}))

    def frame_time(self, path: Path) -> tuple[float, int]:
        meta = json.loads(path.with_name(path.name + ".json").read_text())
        return float(meta["time"]), int(meta["step"])

    def read(self, path: Path) -> dict:
        import meshio
        m = meshio.read(path)
        out = {"x": m.points}
        out.update({k: np.asarray(v) for k, v in m.point_data.items()})
        out["time"] = self.frame_time(path)[0]
        return out

    def index(self, w) -> str:
        rows = "\n".join(f'    <DataSet timestep="{t!r}" group="" part="0" file="snapshots/{n}"/>'
                         for t, _, n, _ in w.frames)
        return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                f"{rows}\n  </Collection>\n</VTKFile>\n")


# the snapshot formats by name (case key output.snapshot_format): a new one is a class with these five members
SNAPSHOT_FORMATS = {f.name: f for f in (XdmfFormat(), VtuFormat())}


def _format_of(path: Path):
    """The format whose frame files end as ``path`` does."""
    for f in SNAPSHOT_FORMATS.values():
        if path.suffix == f.ext:
            return f
    raise ValueError(f"{path}: not a snapshot frame ({', '.join(f.ext for f in SNAPSHOT_FORMATS.values())})")


class SnapshotWriter:
    """Particle snapshots that ParaView opens as a time series, in one of ``SNAPSHOT_FORMATS``.  Every frame is
    written to a temporary name and renamed, and the index is rewritten the same way after it, so a run killed at
    any moment leaves complete frames and a valid index.  Only the particle kinds and fields the case asks for are
    written (float32 unless snapshot_precision = f64).
    """

    def __init__(self, run_dir: Path, kind: np.ndarray, fields, kinds, fmt: str = "xdmf", precision: str = "f32",
                 keep_until: float | None = None):
        self.format = SNAPSHOT_FORMATS[fmt]
        self.dir = Path(run_dir) / "snapshots"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.index = Path(run_dir) / self.format.index_name
        self.fmt = fmt
        self.fields = list(fields)
        self.dtype = np.float64 if precision == "f64" else np.float32
        codes = [KIND_CODES[k] for k in kinds]
        self.sel = np.nonzero(np.isin(kind, codes))[0]
        # (time, step, file name, None) of a whole frame, (time, step, frame number, particles per part) of a frame
        # written in parts (PartSnapshotWriter); resume keeps the frames up to the checkpoint
        self.frames: list[tuple] = _keep_frames(self.dir, self.format.ext, keep_until)
        self._write_index()

    @property
    def count(self) -> int:
        return len(self.sel)

    def write(self, t: float, step: int, arrays: dict):
        """``arrays``: full per-particle numpy arrays (``x`` and the chosen fields), indexed by particle id."""
        name = self._frame_name() + self.format.ext
        data = self._columns(arrays, self.sel)
        tmp = self.dir / (name + ".tmp")
        self.format.write_frame(tmp, name, t, step, data)
        os.replace(tmp, self.dir / name)
        self.frames.append((t, step, name, None))
        self._write_index()

    def _columns(self, arrays: dict, rows) -> dict:
        """The frame's datasets: ``x`` and the chosen fields at ``rows``, in the snapshot's types."""
        data = {}
        for f in ["x"] + self.fields:
            a = np.asarray(arrays[f])[rows]
            if f in ("x", "v"):
                a = pad3(a).astype(self.dtype)
            elif f in ("kind", "surface", "active"):
                a = a.astype(np.int32)
            else:
                a = a.astype(self.dtype)
            data[f] = a
        return data

    def _write_index(self):
        tmp = self.index.with_suffix(self.index.suffix + ".tmp")
        tmp.write_text(self.format.index(self))
        os.replace(tmp, self.index)

    def _frame_name(self) -> str:
        """The next frame's number (frames are numbered on from those kept, whole or in parts)."""
        return f"{len(self.frames):06d}"


class PartSnapshotWriter(SnapshotWriter):
    """Snapshots of a multi-rank run written in parallel (xdmf only): every rank writes the particles it owns to its
    own part of the frame, ``snapshots/NNNNNN.pRRRR.h5`` (its datasets in global-id order, ``id`` the particles'
    global ids; attributes ``time``, ``step``, ``parts``), and rank 0 then indexes the parts in ``snapshots.xdmf``
    as one spatial collection per time (ParaView shows the whole scene).  Nothing is gathered on one rank.
    ``read_snapshot`` reassembles a frame in global order: the same arrays as a one-process run's frame.  A frame
    is indexed only when every part is complete; resume keeps the complete frames up to the checkpoint (on any
    number of ranks)."""

    def __init__(self, run_dir: Path, kind: np.ndarray, fields, kinds, comm, precision: str = "f32",
                 keep_until: float | None = None):
        self.comm = comm
        self.kind = np.asarray(kind)
        self.codes = [KIND_CODES[k] for k in kinds]
        if comm.rank == 0:
            super().__init__(run_dir, kind, fields, kinds, "xdmf", precision, keep_until)
        else:
            self.dir = Path(run_dir) / "snapshots"
            self.index = Path(run_dir) / "snapshots.xdmf"
            self.fmt, self.format, self.fields = "xdmf", SNAPSHOT_FORMATS["xdmf"], list(fields)
            self.dtype = np.float64 if precision == "f64" else np.float32
            self.sel = np.nonzero(np.isin(kind, self.codes))[0]
        self.frames = comm.bcast(self.frames if comm.rank == 0 else None)   # after rank 0's clean-up

    def write_part(self, t: float, step: int, part: dict):
        """``part``: this rank's owned particles, ``gid`` (global ids) and ``x`` and the chosen fields."""
        gid = np.asarray(part["gid"], np.int64)
        rows = np.nonzero(np.isin(self.kind[gid], self.codes))[0]
        rows = rows[np.argsort(gid[rows], kind="stable")]
        stem = self._frame_name()
        name = _part_name(stem, self.comm.rank)
        data = self._columns(part, rows)
        data["id"] = gid[rows]
        tmp = self.dir / (name + ".tmp")
        with h5py.File(tmp, "w") as h:
            h.attrs["time"] = t
            h.attrs["step"] = step
            h.attrs["parts"] = self.comm.size
            h.attrs["part"] = self.comm.rank
            for f, a in data.items():
                h.create_dataset(f, data=a)
        os.replace(tmp, self.dir / name)
        counts = self.comm.allgather(len(rows))          # every part is on disk before the index names it
        self.frames.append((t, step, stem, [int(c) for c in counts]))
        if self.comm.rank == 0:
            self._write_index()


_PART = ".p"


def _part_name(stem: str, r: int) -> str:
    return f"{stem}{_PART}{r:04d}.h5"


def _is_part(path: Path) -> bool:
    parts = path.name.split(".")
    return len(parts) == 3 and parts[1].startswith("p") and parts[1][1:].isdigit()


def _keep_frames(d: Path, ext: str, keep_until) -> list:
    """The frames in ``d`` (whole files and frames in parts) up to ``keep_until``, in time order, deleting the
    others and any frame in parts that is not complete (a run killed while writing it)."""
    frames, groups = [], {}
    for p in sorted(d.glob("*" + ext)):
        if ext == ".h5" and _is_part(p):
            groups.setdefault(p.name.split(".")[0], []).append(p)
            continue
        t, step = _frame_time(p)
        if keep_until is not None and t <= keep_until + 1e-12:
            frames.append((t, step, p.name, None))
        else:
            p.unlink()
            p.with_name(p.name + ".json").unlink(missing_ok=True)
    for stem, files in groups.items():
        with h5py.File(files[0], "r") as h:
            t, step, n = float(h.attrs["time"]), int(h.attrs["step"]), int(h.attrs["parts"])
        names = {_part_name(stem, r) for r in range(n)}
        complete = {p.name for p in files} >= names
        if complete and keep_until is not None and t <= keep_until + 1e-12:
            counts = []
            for r in range(n):
                with h5py.File(d / _part_name(stem, r), "r") as h:
                    counts.append(int(h["x"].shape[0]))
            frames.append((t, step, stem, counts))
        else:
            for p in files:
                p.unlink()
    frames.sort()
    return frames


def _frame_time(path: Path) -> tuple[float, int]:
    return _format_of(path).frame_time(path)


def list_snapshots(run_dir: Path) -> list[tuple[float, Path]]:
    """(time, file) of every snapshot frame of a run folder, in time order (a frame in parts: its part 0, which
    ``read_snapshot`` reads with the others)."""
    d = Path(run_dir) / "snapshots"
    files = []
    for f in SNAPSHOT_FORMATS.values():
        files += [p for p in sorted(d.glob("*" + f.ext)) if not _is_part(p) or p.name.split(".")[1] == "p0000"]
    return sorted((_frame_time(p)[0], p) for p in files)


def read_snapshot(path: Path) -> dict:
    """All arrays of one frame (positions ``x`` always (N, 3), z up)."""
    path = Path(path)
    return _format_of(path).read(path)
