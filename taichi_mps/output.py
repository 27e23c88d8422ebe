"""Run folders: the resolved case, ``summary.json`` and ``probes.h5`` (h5py).  Imported by the simulation driver only,
never by the solver."""
import json
import os
from pathlib import Path

import h5py
import numpy as np

from .config import dump_toml


def write_case(run_dir: Path, raw: dict):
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

    def __init__(self, path: Path, names, units: dict, flush_every: int = 50):
        self.path = Path(path)
        self.names = list(names)
        self.f = h5py.File(self.path, "w")
        self.ds = {}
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
