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


class SnapshotWriter:
    """Particle snapshots that ParaView opens as a time series.

    ``xdmf``: one HDF5 file per frame, ``snapshots/NNNNNN.h5`` (datasets ``x`` (N, 3) and one per field), and the
    index ``snapshots.xdmf`` (a temporal collection of poly-vertex grids).  ``vtu``: ``snapshots/NNNNNN.vtu`` through
    meshio and the index ``snapshots.pvd``.  Every frame is written to a temporary name and renamed, and the index is
    rewritten the same way after it, so a run killed at any moment leaves complete frames and a valid index.
    Only the particle kinds and fields the case asks for are written (float32 unless snapshot_precision = f64).
    """

    def __init__(self, run_dir: Path, kind: np.ndarray, fields, kinds, fmt: str = "xdmf", precision: str = "f32",
                 keep_until: float | None = None):
        self.dir = Path(run_dir) / "snapshots"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.index = Path(run_dir) / ("snapshots.xdmf" if fmt == "xdmf" else "snapshots.pvd")
        self.fmt = fmt
        self.fields = list(fields)
        self.dtype = np.float64 if precision == "f64" else np.float32
        codes = [KIND_CODES[k] for k in kinds]
        self.sel = np.nonzero(np.isin(kind, codes))[0]
        self.frames: list[tuple[float, int, str]] = []   # (time, step, file name)
        ext = ".h5" if fmt == "xdmf" else ".vtu"
        for p in sorted(self.dir.glob("*" + ext)):       # resume: keep the frames up to the checkpoint
            t, step = _frame_time(p)
            if keep_until is not None and t <= keep_until + 1e-12:
                self.frames.append((t, step, p.name))
            else:
                p.unlink()
                p.with_name(p.name + ".json").unlink(missing_ok=True)
        self.frames.sort()
        self._write_index()

    @property
    def count(self) -> int:
        return len(self.sel)

    def write(self, t: float, step: int, arrays: dict):
        """``arrays``: full per-particle numpy arrays (``x`` and the chosen fields), indexed by particle id."""
        k = len(self.frames)
        name = f"{k:06d}" + (".h5" if self.fmt == "xdmf" else ".vtu")
        data = {}
        for f in ["x"] + self.fields:
            a = np.asarray(arrays[f])[self.sel]
            if f in ("x", "v"):
                a = pad3(a).astype(self.dtype)
            elif f in ("kind", "surface", "active"):
                a = a.astype(np.int32)
            else:
                a = a.astype(self.dtype)
            data[f] = a
        final = self.dir / name
        tmp = self.dir / (name + ".tmp")
        if self.fmt == "xdmf":
            import h5py
            with h5py.File(tmp, "w") as h:
                h.attrs["time"] = t
                h.attrs["step"] = step
                for f, a in data.items():
                    h.create_dataset(f, data=a)
        else:
            import meshio
            n = len(data["x"])
            mesh = meshio.Mesh(data["x"], [("vertex", np.arange(n).reshape(-1, 1))],
                               point_data={f: a for f, a in data.items() if f != "x"})
            meshio.write(tmp, mesh, file_format="vtu")
            # VTU has no place for the time that meshio writes: a side file holds it (the .pvd index too)
            (self.dir / (name + ".json")).write_text(json.dumps({"time": t, "step": step}))
        os.replace(tmp, final)
        self.frames.append((t, step, name))
        self._write_index()

    def _write_index(self):
        tmp = self.index.with_suffix(self.index.suffix + ".tmp")
        tmp.write_text(self._xdmf() if self.fmt == "xdmf" else self._pvd())
        os.replace(tmp, self.index)

    def _pvd(self) -> str:
        rows = "\n".join(f'    <DataSet timestep="{t!r}" group="" part="0" file="snapshots/{n}"/>'
                         for t, _, n in self.frames)
        return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                f"{rows}\n  </Collection>\n</VTKFile>\n")

    def _xdmf(self) -> str:
        n = self.count
        prec = 8 if self.dtype == np.float64 else 4
        grids = []
        for t, _, name in self.frames:
            attrs = []
            for f in self.fields:
                if f == "v":
                    attrs.append(f'<Attribute Name="v" AttributeType="Vector" Center="Node"><DataItem '
                                 f'Dimensions="{n} 3" NumberType="Float" Precision="{prec}" Format="HDF">'
                                 f'snapshots/{name}:/v</DataItem></Attribute>')
                else:
                    nt, pr = ("Int", 4) if f in ("kind", "surface", "active") else ("Float", prec)
                    attrs.append(f'<Attribute Name="{f}" AttributeType="Scalar" Center="Node"><DataItem '
                                 f'Dimensions="{n}" NumberType="{nt}" Precision="{pr}" Format="HDF">'
                                 f'snapshots/{name}:/{f}</DataItem></Attribute>')
            grids.append(f'   <Grid Name="t{t!r}" GridType="Uniform"><Time Value="{t!r}"/>'
                         f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>'
                         f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{n} 3" NumberType="Float" '
                         f'Precision="{prec}" Format="HDF">snapshots/{name}:/x</DataItem></Geometry>'
                         + "".join(attrs) + "</Grid>")
        return ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n <Domain>\n'
                '  <Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n'
                + "\n".join(grids) + "\n  </Grid>\n </Domain>\n</Xdmf>\n")


def _frame_time(path: Path) -> tuple[float, int]:
    if path.suffix == ".h5":
        import h5py
        with h5py.File(path, "r") as h:
            return float(h.attrs["time"]), int(h.attrs["step"])
    meta = json.loads(path.with_name(path.name + ".json").read_text())
    return float(meta["time"]), int(meta["step"])


def list_snapshots(run_dir: Path) -> list[tuple[float, Path]]:
    """(time, file) of every snapshot frame of a run folder, in time order."""
    d = Path(run_dir) / "snapshots"
    files = sorted(d.glob("*.h5")) + sorted(d.glob("*.vtu"))
    return sorted((_frame_time(p)[0], p) for p in files)


def read_snapshot(path: Path) -> dict:
    """All arrays of one frame (positions ``x`` always (N, 3), z up)."""
    path = Path(path)
    if path.suffix == ".h5":
        import h5py
        with h5py.File(path, "r") as h:
            out = {k: h[k][...] for k in h.keys()}
            out["time"] = float(h.attrs["time"])
            return out
    import meshio
    m = meshio.read(path)
    out = {"x": m.points}
    out.update({k: np.asarray(v) for k, v in m.point_data.items()})
    out["time"] = _frame_time(path)[0]
    return out
