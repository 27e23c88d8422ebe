"""Off-screen GGUI frames: particles coloured by pressure, speed or kind, the tank's outline, walls faint or clipped,
and a caption and a colour bar with tick values written on by matplotlib (no GUI window decorations).

Used by ``--render`` during a run (frames from the solver's arrays) and by ``python -m taichi_mps render RUN_DIR``
(frames from saved snapshots).  GGUI draws through Vulkan: on a GPU server the NVIDIA driver's, on a CPU-only machine
a software driver (Debian: ``apt-get install libvulkan1 mesa-vulkan-drivers``).  Without one, :class:`RenderUnavailable`
carries a one-line message with that fix.  Nothing here is allocated unless a frame is asked for.

Camera (case ``[render]``, defaults from the tank): 3-D, a three-quarter view from the y < 0 side, above the fluid;
2-D, a front view of the x-z plane.  Walls: ``faint`` draws the wall layer light grey and clips the walls whose face
looks at the camera (so the water behind them is visible); ``hidden`` draws no walls; ``all`` draws every wall.
Ghost particles are never drawn.
"""
import math
import time
from pathlib import Path

import numpy as np

from .geometry import FLUID, WALL

# a perceptually ordered blue -> cyan -> yellow -> red map (anchors of a "turbo"-like scale)
_ANCHORS = np.array([[0.19, 0.07, 0.23], [0.16, 0.47, 0.91], [0.10, 0.82, 0.76], [0.64, 0.98, 0.24],
                     [0.98, 0.73, 0.21], [0.85, 0.22, 0.05], [0.48, 0.02, 0.01]], dtype=np.float32)
FIELD_LABEL = {"pressure": ("p", "kPa", 1e-3), "speed": ("|u|", "m/s", 1.0), "kind": ("kind", "", 1.0)}


from .errors import RenderUnavailable  # noqa: E402,F401  (re-exported)


def colour_map(v: np.ndarray) -> np.ndarray:
    """Values in [0, 1] -> RGB (N, 3) float32."""
    v = np.clip(np.nan_to_num(np.asarray(v, np.float64), nan=0.0), 0.0, 1.0) * (len(_ANCHORS) - 1)
    k = np.minimum(v.astype(int), len(_ANCHORS) - 2)
    f = (v - k)[:, None]
    return ((1 - f) * _ANCHORS[k] + f * _ANCHORS[k + 1]).astype(np.float32)


def tank_edges(case) -> np.ndarray:
    """Segment end points (2E, 3) of the tank's outline in the render's 3-D frame (z up; 2-D cases in the x-z
    plane at y = 0): the floor and walls, and the lid when the tank has one."""
    if case.dim == 2:
        L, H = case.tank[0], case.tank[1]
        corners = [(0, 0), (L, 0), (L, 0), (L, H), (0, 0), (0, H)] + ([(0, H), (L, H)] if case.lid else [])
        return np.array([(x, 0.0, z) for x, z in corners], np.float32)
    L, W, H = case.tank
    out = []
    for a, b in (((0, 0), (L, 0)), ((L, 0), (L, W)), ((L, W), (0, W)), ((0, W), (0, 0))):
        out += [(*a, 0.0), (*b, 0.0), (*a, H), (*b, H)]           # floor edge and top edge
        out += [(*a, 0.0), (*a, H)]                                # vertical edge
    return np.array(out, np.float32)


def annotate(png: Path, caption: str, bar=None):
    """Write the caption (top left) and a colour bar with tick values and its label (right) onto a rendered frame,
    with matplotlib: plain text on the picture, no window decorations.  ``bar``: (name, unit, scale, vmax) or None."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colorbar import ColorbarBase
    from matplotlib.colors import ListedColormap, Normalize
    img = plt.imread(png)
    h, w = img.shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(img, interpolation="nearest")
    ax.set_axis_off()
    fs = max(7.0, h / 45)
    fig.text(0.012, 0.975, caption, ha="left", va="top", fontsize=fs, color="0.1")
    if bar is not None:
        name, unit, scale, vmax = bar
        cax = fig.add_axes([0.64, 0.085, 0.33, 0.028])       # bottom right, below the tank in the default views
        cmap = ListedColormap(colour_map(np.linspace(0.0, 1.0, 256)))
        cb = ColorbarBase(cax, cmap=cmap, norm=Normalize(0.0, vmax * scale), orientation="horizontal")
        cb.ax.tick_params(labelsize=0.85 * fs, colors="0.1")
        fig.text(0.63, 0.099, f"{name} ({unit})", ha="right", va="center", fontsize=0.9 * fs, color="0.1")
    fig.savefig(png, dpi=100)
    plt.close(fig)


def default_camera(case):
    """(position, lookat, up) for the case's tank, in the 3-D frame (2-D runs are drawn in the x-z plane)."""
    r = case.render
    tank = list(case.tank) if case.dim == 3 else [case.tank[0], 0.0, case.tank[1]]
    top = max(b.hi[-1] for b in case.fluid)
    L, W, Hz = tank
    aspect = r["resolution"][0] / r["resolution"][1]
    tan = math.tan(math.radians(r["fov"]) / 2)
    if case.dim == 3:
        look = [L / 2, W / 2, 0.35 * max(top, 0.5 * Hz)]
        span = max(L, W)
        dist = 1.0 * max(0.5 * span / tan, 0.5 * Hz / tan)
        d = np.array([-0.25, -1.0, 0.55])
        d /= np.linalg.norm(d)
        pos = list(np.array(look) + dist * d)
    else:
        look = [L / 2, 0.0, 0.5 * min(Hz, max(top * 1.3, 0.5 * Hz))]
        dist = 1.08 * max(0.5 * L / (tan * aspect), 0.5 * min(Hz, 1.3 * top + 0.1 * L) / tan)
        pos = [L / 2, -dist, look[2]]
    if r["camera_position"]:
        pos = list(r["camera_position"])
    if r["camera_lookat"]:
        look = list(r["camera_lookat"])
    return pos, look, [0.0, 0.0, 1.0]


class FrameRenderer:
    """Renders particle arrays to PNG files with an invisible GGUI window.  Fields are sized on the first frame."""

    def __init__(self, case, n_max: int):
        import taichi as ti
        self.ti = ti
        self.case = case
        r = case.render
        self.res = tuple(int(v) for v in r["resolution"])
        try:
            self.window = ti.ui.Window("taichi_mps", self.res, show_window=False, vsync=False)
        except Exception as e:  # no Vulkan loader / device
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise RenderUnavailable(
                f"rendering skipped: GGUI found no Vulkan device ({msg[:80]}); on Debian/Ubuntu install one with "
                "`apt-get install libvulkan1 mesa-vulkan-drivers` (CPU) or the NVIDIA driver's Vulkan ICD (GPU)") from None
        self.scene = self.window.get_scene()
        self.canvas = self.window.get_canvas()
        self.camera = ti.ui.Camera()
        self.n = max(1, int(n_max))
        self.xf = ti.Vector.field(3, ti.f32, shape=self.n)
        self.cf = ti.Vector.field(3, ti.f32, shape=self.n)
        self.xw = ti.Vector.field(3, ti.f32, shape=self.n)
        self.cw = ti.Vector.field(3, ti.f32, shape=self.n)
        edges = tank_edges(case)
        self.tank_v = ti.Vector.field(3, ti.f32, shape=len(edges))   # the tank's outline, drawn in every frame
        self.tank_v.from_numpy(edges)
        self.pos, self.look, self.up = default_camera(case)
        H = max(b.hi[-1] for b in case.fluid)
        self.vmax = r["max_value"] or (case.density * case.gravity * H if r["field"] == "pressure" else case.u_ref)
        self.frame_times = []

    def caption(self, t: float) -> str:
        return f"{self.case.name}  {self.case.dim}-D  l0 = {self.case.l0:g} m  t = {t:.3f} s"

    def _walls_visible(self, x: np.ndarray) -> np.ndarray:
        mode = self.case.render["walls"]
        if mode == "all":
            return np.ones(len(x), bool)
        if mode == "hidden":
            return np.zeros(len(x), bool)
        tank = list(self.case.tank) if self.case.dim == 3 else [self.case.tank[0], 0.0, self.case.tank[1]]
        keep = np.ones(len(x), bool)
        for a in range(3):
            if self.case.dim == 2 and a == 1:
                continue
            if self.pos[a] < 0:
                keep &= x[:, a] > 0
            if self.pos[a] > tank[a]:
                keep &= x[:, a] < tank[a]
        return keep

    def frame(self, path: Path, t: float, x: np.ndarray, kind: np.ndarray, p=None, v=None, active=None) -> float:
        """Draw one frame of (N, 3) positions (z up) and write ``path``; returns the seconds it took."""
        t0 = time.perf_counter()
        x = np.asarray(x, np.float32)
        ok = np.ones(len(x), bool) if active is None else np.asarray(active).astype(bool)
        ok &= np.all(np.isfinite(x), axis=1)
        fl = ok & (kind == FLUID)
        field = self.case.render["field"]
        if field == "pressure" and p is not None:
            val = np.asarray(p)[fl] / self.vmax
        elif field == "speed" and v is not None:
            val = np.linalg.norm(np.asarray(v)[fl], axis=1) / self.vmax
        else:
            val = np.full(fl.sum(), 0.3)
        col = colour_map(val)
        r = self.case.render["radius_scale"] * self.case.l0
        self.camera.position(*self.pos)
        self.camera.lookat(*self.look)
        self.camera.up(*self.up)
        self.camera.fov(self.case.render["fov"])
        self.scene.set_camera(self.camera)
        self.scene.ambient_light((0.75, 0.75, 0.75))
        self.scene.point_light(pos=tuple(np.array(self.pos) + np.array([0.0, 0.0, 2.0])), color=(0.5, 0.5, 0.5))
        nf = int(fl.sum())
        if nf:
            buf = np.zeros((self.n, 3), np.float32)
            buf[:nf] = x[fl]
            self.xf.from_numpy(buf)
            cb = np.zeros((self.n, 3), np.float32)
            cb[:nf] = col
            self.cf.from_numpy(cb)
            self.scene.particles(self.xf, radius=r, per_vertex_color=self.cf, index_count=nf)
        wl = ok & (kind == WALL)
        wl[wl] = self._walls_visible(x[wl])
        nw = int(wl.sum())
        if nw:
            buf = np.zeros((self.n, 3), np.float32)
            buf[:nw] = x[wl]
            self.xw.from_numpy(buf)
            self.scene.particles(self.xw, radius=0.6 * r, color=(0.78, 0.78, 0.80), index_count=nw)
        self.scene.lines(self.tank_v, width=2.0, color=(0.35, 0.35, 0.40))
        self.canvas.set_background_color((1.0, 1.0, 1.0))
        self.canvas.scene(self.scene)
        path = Path(path)
        tmp = path.with_name(path.stem + ".tmp.png")
        self.window.save_image(str(tmp))
        annotate(tmp, self.caption(t), None if field == "kind" else (*FIELD_LABEL[field], self.vmax))
        tmp.replace(path)
        dt = time.perf_counter() - t0
        self.frame_times.append(dt)
        return dt

