"""The Gaussian-splat map: raw parameters on torch tensors, and standard 3DGS ``.ply`` read/write.

`GaussianMap` holds the *raw* (optimised) parameters — log-scales, opacity logits, SH
coefficients — like 3DGS does, and gives the activated views (`scales`, `opacities`, `colors`)
the renderer takes. Isotropic splats (one scale, no rotation) are the default; anisotropic
splats carry 3 log-scales and optionally a quaternion. Only the degree-0 colour is rendered;
higher SH bands (`sh_rest`) are read from files and kept so a round trip loses nothing.

Maps are values: `select`, `remove`, `add` and `clone` return new maps (tensors are copied or
indexed, never shared for writing), so callers write ``gmap = gmap.add(new)``.

`.ply` layout (the 3DGS ecosystem's, binary little endian, all float32): ``x y z nx ny nz
f_dc_0..2 f_rest_0..(3K-1) opacity scale_0..2 rot_0..3``, f_rest channel-major (all K
coefficients of R, then G, then B), opacity as a logit, scales as logs, rot as (w, x, y, z).
Isotropic maps are written with three equal scales and the identity rotation; on reading, a
file whose every row has three equal scales and exactly (1, 0, 0, 0) rotation loads as an
isotropic map, and a file with identity rotations everywhere loads with ``quats=None``. So a
float32 map → file → map → file round trip is bit-exact in both directions.
"""

from __future__ import annotations

import dataclasses
import enum
import io
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from drake_riskview import splat_formats
from drake_riskview.atomic import write_bytes
from drake_riskview.checks import nonnegative, positive
from drake_riskview.errors import InputError, MapFileError

SH_C0 = 0.28209479177387814  # degree-0 real spherical-harmonic constant 1 / (2 √π)
PRIOR_KEYS = ("means", "opacities", "colors", "log_scales")


def rgb_to_sh0(rgb: torch.Tensor) -> torch.Tensor:
    """Inverse of the degree-0 colour activation: [N, 3] colour in [0, 1] -> sh0 [N, 3]."""
    return (rgb - 0.5) / SH_C0


def _logit(p: torch.Tensor) -> torch.Tensor:
    return torch.log(p) - torch.log1p(-p)


class GaussianMap:
    """A set of N Gaussian splats (raw parameters; see the module docstring).

    Attributes (torch tensors on one device, one float dtype):
      means [N, 3] metres, world frame; log_scales [N, 1] (isotropic) or [N, 3], log metres;
      quats [N, 4] (w, x, y, z) or None (isotropic / axis-aligned); opacity_logits [N];
      sh0 [N, 3] (3DGS f_dc); sh_rest [N, K, 3] (higher SH bands, K may be 0);
      fisher_prior: dict key -> [N, d] running Fisher prior per parameter block (keys
      PRIOR_KEYS; shapes means [N,3], opacities [N,1], colors [N,3], log_scales like log_scales).
    """

    def __init__(
        self,
        means: torch.Tensor,  # [N, 3] metres
        log_scales: torch.Tensor,  # [N, 1] or [N, 3] log metres
        opacity_logits: torch.Tensor,  # [N]
        sh0: torch.Tensor,  # [N, 3]
        sh_rest: torch.Tensor | None = None,  # [N, K, 3]
        quats: torch.Tensor | None = None,  # [N, 4] (w, x, y, z)
        fisher_prior: dict[str, torch.Tensor] | None = None,
        background: torch.Tensor | None = None,  # [3] RGB in [0, 1]; None = the renderer's
    ):
        n = means.shape[0] if means.ndim == 2 else -1
        if means.ndim != 2 or means.shape[1] != 3:
            raise InputError(f"means must be [N, 3], got {tuple(means.shape)}")
        if log_scales.ndim != 2 or log_scales.shape[0] != n or log_scales.shape[1] not in (1, 3):
            raise InputError(f"log_scales must be [N, 1] or [N, 3] (N={n}), got {tuple(log_scales.shape)}")
        if tuple(opacity_logits.shape) != (n,):
            raise InputError(f"opacity_logits must be [N] (N={n}), got {tuple(opacity_logits.shape)}")
        if tuple(sh0.shape) != (n, 3):
            raise InputError(f"sh0 must be [N, 3] (N={n}), got {tuple(sh0.shape)}")
        if sh_rest is None:
            sh_rest = means.new_zeros(n, 0, 3)
        if sh_rest.ndim != 3 or sh_rest.shape[0] != n or sh_rest.shape[2] != 3:
            raise InputError(f"sh_rest must be [N, K, 3] (N={n}), got {tuple(sh_rest.shape)}")
        if quats is not None and tuple(quats.shape) != (n, 4):
            raise InputError(f"quats must be [N, 4] (w, x, y, z) or None, got {tuple(quats.shape)}")
        if quats is not None and log_scales.shape[1] == 1:
            raise InputError("an isotropic map (log_scales [N, 1]) has no rotation; pass quats=None")
        self.means, self.log_scales, self.opacity_logits = means, log_scales, opacity_logits
        self.sh0, self.sh_rest, self.quats = sh0, sh_rest, quats
        self.background = background
        self.fisher_prior = self._zero_prior() if fisher_prior is None else dict(fisher_prior)
        for k in PRIOR_KEYS:
            want = (n, self._prior_width(k))
            got = self.fisher_prior.get(k)
            if got is None or tuple(got.shape) != want:
                raise InputError(f"fisher_prior[{k!r}] must be {want}, got {None if got is None else tuple(got.shape)}")

    @property
    def background(self) -> torch.Tensor | None:
        """The colour [3] in [0, 1] seen where no splat is (the mapper estimates it from sky
        pixels), or None for the renderer's RenderConfig.background."""
        return self._background

    @background.setter
    def background(self, value) -> None:
        if value is not None:
            value = torch.as_tensor(value, dtype=self.means.dtype, device=self.means.device).detach().clone()
            problem = _background_problem(value.cpu().numpy())
            if problem:
                raise InputError(f"{problem}, got {value.tolist()}")
        self._background = value

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_activated(
        cls,
        means: torch.Tensor,  # [N, 3] metres
        scales: torch.Tensor,  # [N, 1] or [N, 3] metres
        opacities: torch.Tensor,  # [N] in (0, 1)
        colors: torch.Tensor,  # [N, 3] in [0, 1]
        quats: torch.Tensor | None = None,  # [N, 4]
    ) -> GaussianMap:
        """A map from activated values (inverting the activations): scales > 0, opacities in
        (0, 1) (their logits are finite), colours finite."""
        s, o, c = (t.detach().cpu().numpy() for t in (scales, opacities, colors))
        for name, ok in (("scales (> 0 metres)", s > 0), ("opacities (in (0, 1))", (o > 0) & (o < 1)),
                         ("colors (finite)", np.isfinite(c))):
            if not np.all(ok):
                raise InputError(f"from_activated: {name} fails for {int((~ok).sum())} of {ok.size} values")
        return cls(means, torch.log(scales), _logit(opacities), rgb_to_sh0(colors), None, quats)

    @classmethod
    def empty(cls, *, anisotropic: bool = False, dtype=torch.float32, device="cpu") -> GaussianMap:
        z = lambda *s: torch.zeros(*s, dtype=dtype, device=device)
        return cls(z(0, 3), z(0, 3 if anisotropic else 1), z(0), z(0, 3), z(0, 0, 3), None)

    def _prior_width(self, key: str) -> int:
        return {"means": 3, "opacities": 1, "colors": 3, "log_scales": self.log_scales.shape[1]}[key]

    def parameters_per_splat(self, keys) -> int:
        """How many scalar parameters one splat has in the blocks `keys` (e.g. fisher.PARAM_SETS)."""
        return sum(self._prior_width(k) for k in keys)

    def _zero_prior(self) -> dict[str, torch.Tensor]:
        n = self.means.shape[0]
        return {k: self.means.new_zeros(n, self._prior_width(k)) for k in PRIOR_KEYS}

    # -- activated views ------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def isotropic(self) -> bool:
        return self.log_scales.shape[1] == 1

    @property
    def device(self) -> torch.device:
        return self.means.device

    @property
    def dtype(self) -> torch.dtype:
        return self.means.dtype

    def scales(self) -> torch.Tensor:
        """[N, 1 | 3] metres."""
        return torch.exp(self.log_scales)

    def opacities(self) -> torch.Tensor:
        """[N] in (0, 1)."""
        return torch.sigmoid(self.opacity_logits)

    def colors(self) -> torch.Tensor:
        """[N, 3] degree-0 colour clamp(0.5 + C0·sh0, 0, 1)."""
        return torch.clamp(0.5 + SH_C0 * self.sh0, 0.0, 1.0)

    def parameters(self) -> dict[str, torch.Tensor]:
        """The optimisable raw tensors by name (quats only when present; sh_rest excluded)."""
        p = {"means": self.means, "log_scales": self.log_scales,
             "opacity_logits": self.opacity_logits, "sh0": self.sh0}
        if self.quats is not None:
            p["quats"] = self.quats
        return p

    def requires_grad_(self, flag: bool = True) -> GaussianMap:
        for t in self.parameters().values():
            t.requires_grad_(flag)
        return self

    def detach(self) -> GaussianMap:
        """A map sharing storage but cut from any autograd graph."""
        return self._map(lambda t: t.detach())

    # -- set operations (return new maps) -------------------------------------------------------
    def _map(self, fn, prior_fn=None) -> GaussianMap:
        prior_fn = fn if prior_fn is None else prior_fn
        return GaussianMap(
            fn(self.means), fn(self.log_scales), fn(self.opacity_logits), fn(self.sh0),
            fn(self.sh_rest), None if self.quats is None else fn(self.quats),
            {k: prior_fn(v) for k, v in self.fisher_prior.items()}, self.background,
        )

    def clone(self) -> GaussianMap:
        """A deep copy, detached from any graph."""
        return self._map(lambda t: t.detach().clone())

    def to(self, device=None, dtype=None) -> GaussianMap:
        """A copy on `device` and/or in float `dtype`."""
        return self._map(lambda t: t.detach().to(device=device, dtype=dtype))

    def select(self, mask: torch.Tensor) -> GaussianMap:
        """The splats where `mask` [N] bool is True (or at long indices [M]); prior follows."""
        mask = torch.as_tensor(mask, device=self.device)
        if mask.dtype == torch.bool and tuple(mask.shape) != (len(self),):
            raise InputError(f"select mask must be bool [N={len(self)}], got {tuple(mask.shape)}")
        return self._map(lambda t: t.detach()[mask].clone())

    def remove(self, mask: torch.Tensor) -> GaussianMap:
        """The map without the splats where `mask` [N] bool is True."""
        mask = torch.as_tensor(mask, device=self.device, dtype=torch.bool)
        if tuple(mask.shape) != (len(self),):
            raise InputError(f"remove mask must be bool [N={len(self)}], got {tuple(mask.shape)}")
        return self.select(~mask)

    def add(self, other: GaussianMap) -> GaussianMap:
        """This map followed by `other` (same isotropy; SH bands padded with zeros; rotations
        filled with identity when only one side has them). `other`'s prior is kept (a freshly
        built map has zeros)."""
        if self.isotropic != other.isotropic:
            raise InputError("cannot add an isotropic and an anisotropic map; convert one first")
        other = other.to(self.device, self.dtype)
        k = max(self.sh_rest.shape[1], other.sh_rest.shape[1])

        def pad(sh: torch.Tensor) -> torch.Tensor:
            return torch.cat([sh, sh.new_zeros(sh.shape[0], k - sh.shape[1], 3)], 1)

        def quats_of(m: GaussianMap) -> torch.Tensor:
            if m.quats is not None:
                return m.quats.detach()
            q = m.means.new_zeros(len(m), 4)
            q[:, 0] = 1.0
            return q

        quats = None
        if self.quats is not None or other.quats is not None:
            quats = torch.cat([quats_of(self), quats_of(other)])
        cat = lambda a, b: torch.cat([a.detach(), b.detach()])
        return GaussianMap(
            cat(self.means, other.means), cat(self.log_scales, other.log_scales),
            cat(self.opacity_logits, other.opacity_logits), cat(self.sh0, other.sh0),
            cat(pad(self.sh_rest), pad(other.sh_rest)), quats,
            {key: cat(self.fisher_prior[key], other.fisher_prior[key]) for key in PRIOR_KEYS},
            self.background if self.background is not None else other.background,
        )

    concat = add

    def __repr__(self) -> str:
        kind = "isotropic" if self.isotropic else ("anisotropic" if self.quats is not None else "axis-aligned")
        return (f"GaussianMap(N={len(self)}, {kind}, sh_rest K={self.sh_rest.shape[1]}, "
                f"{self.dtype}, {self.device})")


def random_room_map(
    n: int,
    *,
    room_size=(6.0, 5.0, 2.5),  # metres (x, y, z) of a box room with a corner at the origin
    scale_range=(0.03, 0.08),  # metres, isotropic std drawn log-uniformly
    seed: int = 0,
    dtype=torch.float32,
) -> GaussianMap:
    """A synthetic map: `n` opaque-ish random splats on the walls, floor and ceiling of a box room,
    for tests and benchmarks (a camera inside sees realistic coverage)."""
    if int(nonnegative("n (splats)", n)) != n:
        raise InputError(f"n must be a whole number of splats, got {n}")
    room_size = [positive("room_size (metres)", v) for v in room_size]
    if len(room_size) != 3 or not 0 < positive("scale_range[0]", scale_range[0]) <= positive("scale_range[1]", scale_range[1]):
        raise InputError(f"random_room_map needs room_size (x, y, z) and scale_range (lo <= hi) metres, got "
                         f"{room_size} and {scale_range}")
    g = torch.Generator().manual_seed(seed)
    L = torch.tensor(room_size, dtype=torch.float64)
    areas = torch.tensor([L[1] * L[2], L[1] * L[2], L[0] * L[2], L[0] * L[2], L[0] * L[1], L[0] * L[1]])
    face = torch.multinomial(areas / areas.sum(), n, replacement=True, generator=g)
    p = torch.rand(n, 3, generator=g, dtype=torch.float64) * L
    axis, side = face // 2, face % 2
    p[torch.arange(n), axis] = side.to(torch.float64) * L[axis]
    lo, hi = math.log(scale_range[0]), math.log(scale_range[1])
    log_s = lo + (hi - lo) * torch.rand(n, 1, generator=g, dtype=torch.float64)
    logits = 1.0 + 2.0 * torch.rand(n, generator=g, dtype=torch.float64)
    sh0 = rgb_to_sh0(torch.rand(n, 3, generator=g, dtype=torch.float64))
    return GaussianMap(p, log_s, logits, sh0).to(dtype=dtype)


# ------------------------------------------------------------------------------------------------
# .ply I/O
# ------------------------------------------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


# The INRIA 3DGS reader (and SIBR viewers) expect degree-3 SH, i.e. 45 f_rest properties,
# unless started with --sh_degree 0: run outputs are written at this degree.
VIEWER_SH_DEGREE = 3


def sh_rest_bands(sh_degree: int) -> int:
    """Higher-band SH coefficients per channel of degree `sh_degree`: (d + 1)² − 1 (3 → 15)."""
    if isinstance(sh_degree, bool) or not isinstance(sh_degree, int) or sh_degree < 0:
        raise InputError(f"sh_degree must be an integer >= 0, got {sh_degree!r}")
    return (sh_degree + 1) ** 2 - 1


def padded_sh_rest(gmap: GaussianMap, sh_degree: int | None) -> torch.Tensor:
    """`gmap.sh_rest` [N, K, 3] zero-padded to degree `sh_degree`'s bands (None: as is).
    A map with more bands than the degree holds is refused rather than truncated."""
    rest = gmap.sh_rest
    if sh_degree is None:
        return rest
    k = sh_rest_bands(sh_degree)
    if rest.shape[1] > k:
        raise InputError(f"the map has {rest.shape[1]} higher SH bands, more than degree {sh_degree} "
                         f"holds ({k}); save with sh_degree=None or a higher degree")
    pad = rest.new_zeros((rest.shape[0], k - rest.shape[1], 3))
    return torch.cat([rest, pad], 1)


def save_ply(gmap: GaussianMap, path: str | os.PathLike, *, sh_degree: int | None = None) -> None:
    """Write `gmap` as a standard 3DGS binary little-endian .ply (float32), atomically.

    `sh_degree` None writes the map's own SH bands; an integer pads ``f_rest_*`` with zeros to
    that degree (`VIEWER_SH_DEGREE` = 3 gives the 45 fields INRIA/SIBR viewers expect). Refuses
    (InputError) a folder as `path` and a map that `load_ply` would refuse (see
    `_values_problem`), so every file written can be read back."""
    if Path(path).is_dir():
        raise InputError(f"cannot save the splat map to {path}: it is a folder; give a file name such as "
                         f"{Path(path) / 'map.ply'}")
    sh_rest = padded_sh_rest(gmap, sh_degree)
    n, k = len(gmap), sh_rest.shape[1]
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * k)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    g = gmap.to("cpu")
    f32 = lambda t: t.detach().numpy().astype("<f4")
    cols = [f32(g.means), np.zeros((n, 3), "<f4"), f32(g.sh0),
            f32(sh_rest.cpu().transpose(1, 2).reshape(n, 3 * k)), f32(g.opacity_logits)[:, None],
            f32(g.log_scales.expand(n, 3))]
    if g.quats is None:
        q = np.zeros((n, 4), "<f4")
        q[:, 0] = 1.0
    else:
        q = f32(g.quats)
    cols.append(q)
    data = np.ascontiguousarray(np.concatenate(cols, 1), dtype="<f4")
    problem = _values_problem(dict(zip(names, data.T)),
                              None if g.background is None else g.background.numpy())
    if problem:
        raise InputError(f"cannot save the splat map to {path}: {problem} (load_ply would refuse the file)")
    header = "ply\nformat binary_little_endian 1.0\ncomment drake_riskview GaussianMap\n"
    if g.background is not None:  # a comment: other 3DGS readers skip it
        header += _BACKGROUND_COMMENT + " ".join(repr(float(c)) for c in g.background) + "\n"
    header += f"element vertex {n}\n" + "".join(f"property float {m}\n" for m in names)
    header += "end_header\n"
    write_bytes(path, header.encode("ascii") + data.tobytes())


_BACKGROUND_COMMENT = "comment background "  # PLY header line: the map's background RGB
# exp(log-scale) must stay finite in float32, the file's type.
_MAX_LOG_SCALE = math.log(float(np.finfo(np.float32).max))


def _background_problem(rgb: np.ndarray) -> str | None:
    """Why `rgb` is not a background colour (3 values in [0, 1]), or None."""
    rgb = np.asarray(rgb, dtype=float)
    if rgb.shape != (3,) or not (np.all(np.isfinite(rgb)) and np.all((rgb >= 0) & (rgb <= 1))):
        return "background must be 3 finite RGB values in [0, 1]"
    return None


def _values_problem(columns: dict[str, np.ndarray], background: np.ndarray | None) -> str | None:
    """Why the vertex property columns (name -> [N] values, 3DGS names) and background [3] or
    None are not a valid splat map, naming the property, or None. The one rule for load and save:
    every value finite, exp(scale_*) finite in float32, rotations non-zero, background in [0, 1]."""
    for name, col in columns.items():
        if not np.all(np.isfinite(col)):
            return f"non-finite values in property {name}"
    for name in ("scale_0", "scale_1", "scale_2"):
        if name in columns and np.any(columns[name] > _MAX_LOG_SCALE):
            return (f"property {name} (a log-scale) reaches {float(columns[name].max()):g}: the scale "
                    f"exp({name}) is infinite in float32 (the largest allowed is {_MAX_LOG_SCALE:.2f})")
    rot = [columns[f"rot_{i}"] for i in range(4) if f"rot_{i}" in columns]
    if len(rot) == 4 and np.any(np.abs(np.stack(rot, 1)).sum(1) == 0):
        return "zero quaternion in properties rot_0..rot_3 (a rotation needs a non-zero (w, x, y, z))"
    if background is not None:
        return _background_problem(background)
    return None


@dataclass(frozen=True)
class PlyElement:
    """One element of a PLY header: its name, row count and (property name, numpy type) pairs;
    `fixed` False when it has list properties (its rows have no fixed size)."""

    name: str
    count: int
    props: tuple[tuple[str, str], ...]
    fixed: bool = True

    @property
    def names(self) -> list[str]:
        return [m for m, _ in self.props]


@dataclass(frozen=True)
class PlyHeader:
    """A PLY header: format, elements in file order, body offset (bytes) and the background RGB
    of a `_BACKGROUND_COMMENT` line or None."""

    format: str
    elements: tuple[PlyElement, ...]
    offset: int
    background: list[float] | None


def _parse_header(raw: bytes, path) -> PlyHeader:
    """The PLY header of `raw`; MapFileError for a malformed one or a list property of the vertex
    element (lists are not splat data)."""
    if not raw.startswith(b"ply"):
        raise MapFileError(f"{path} is not a PLY file (it does not start with 'ply')")
    lines, offset = _header_lines(raw, path)
    fmt, elements, background = None, [], None
    for line in lines[1:]:
        tok = line.split()
        if line.startswith(_BACKGROUND_COMMENT):
            try:
                background = [float(v) for v in tok[2:]]
            except ValueError:
                background = []
            if len(background) != 3 or not all(math.isfinite(v) for v in background):
                raise MapFileError(f"{path}: malformed header line {line!r} (want 3 RGB values)")
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            if not re.fullmatch(r"\d+", tok[2]):
                raise MapFileError(f"{path}: bad {tok[1]} count {tok[2]!r}")
            elements.append(PlyElement(tok[1], int(tok[2]), ()))
        elif tok[0] == "property" and elements:
            e = elements[-1]
            if len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1] = dataclasses.replace(e, props=e.props + ((tok[2], _PLY_TYPES[tok[1]]),))
            elif e.name == "vertex":
                raise MapFileError(f"{path}: unsupported vertex property line {line!r} (lists are not splat data)")
            else:
                elements[-1] = dataclasses.replace(e, fixed=False)
        elif tok[0] not in ("property", "element"):
            raise MapFileError(f"{path}: malformed PLY header line {line!r}")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise MapFileError(f"{path}: unsupported PLY format {fmt!r}; use binary_little_endian, binary_big_endian or ascii")
    return PlyHeader(fmt, tuple(elements), offset, background)


def _header_lines(raw: bytes, path) -> tuple[list[str], int]:
    """The header lines before the line that is exactly 'end_header' (so a comment mentioning it
    does not end the header), and the body offset just after that line."""
    lines, start = [], 0
    while True:
        nl = raw.find(b"\n", start)
        if nl < 0:
            raise MapFileError(f"{path}: PLY header has no 'end_header' line (truncated or not a PLY file)")
        line = raw[start:nl].decode("ascii", errors="replace").rstrip("\r")
        start = nl + 1
        if line.strip() == "end_header":
            return lines, start
        lines.append(line)


def load_ply(path: str | os.PathLike, *, dtype=torch.float32, device="cpu") -> GaussianMap:
    """Read a splat map file into a `GaussianMap`: every format `export_gsplat` writes. A file
    starting with a PLY header is a standard 3DGS .ply (binary either endianness, or ascii) or,
    when it has a ``chunk`` element and packed vertices, SuperSplat's compressed .ply; a file
    without one is read as antimatter15's headerless .splat when its name ends in ``.splat``
    (`splat_formats`: layouts and what they lose).

    Raises MapFileError naming the file and the problem (missing, unknown format, truncated,
    malformed, missing properties, non-finite values).
    """
    path = Path(path)
    if not path.is_file():
        raise MapFileError(f"splat map file {path} does not exist")
    raw = path.read_bytes()
    if not raw.startswith(b"ply") and path.suffix.lower() == ".splat":
        return _map_from_columns(_decoded_columns(splat_formats.read_splat(raw, path)), None, path, dtype, device)
    if not raw.startswith(b"ply"):
        raise MapFileError(f"{path} is not a PLY file (it does not start with 'ply') and its name does not end in "
                           f".splat; give a 3DGS .ply, a SuperSplat compressed .ply or an antimatter15 .splat")
    header = _parse_header(raw, path)
    if splat_formats.is_compressed_ply(header.elements):
        columns = _decoded_columns(splat_formats.read_compressed_ply(raw, header, path))
    else:
        columns = _standard_columns(raw, header, path)
    return _map_from_columns(columns, header.background, path, dtype, device)


def _standard_columns(raw: bytes, header: PlyHeader, path) -> dict[str, np.ndarray]:
    """name -> [N] values of the vertex properties of a standard 3DGS .ply (the vertex element
    first, since its rows are read from the body's start)."""
    vertex = [e for e in header.elements if e.name == "vertex"]
    if not vertex:
        raise MapFileError(f"{path}: PLY file has no 'element vertex' (not a splat map)")
    if header.elements[0].name != "vertex":
        raise MapFileError(f"{path}: the vertex element must come first in a splat .ply")
    n, props, offset = vertex[0].count, vertex[0].props, header.offset
    names = [p for p, _ in props]
    if len(set(names)) != len(names):
        raise MapFileError(f"{path}: duplicate vertex property names")
    missing = [m for m in _REQUIRED_PROPERTIES if m not in names]
    if missing:
        raise MapFileError(f"{path}: missing 3DGS vertex properties {missing} (is it a Gaussian-splat .ply?)")
    if header.format == "ascii":
        text = raw[offset:].decode("ascii", errors="replace").split()
        if len(text) < n * len(props):
            raise MapFileError(f"{path}: ascii body has {len(text)} values, expected {n * len(props)} (truncated)")
        try:
            arr = np.array(text[: n * len(props)], dtype=np.float64).reshape(n, len(props))
        except ValueError as e:
            raise MapFileError(f"{path}: ascii body is malformed: {e}") from None
        return {m: arr[:, i].astype(t) for i, (m, t) in enumerate(props)}
    end = "<" if header.format == "binary_little_endian" else ">"
    dt = np.dtype([(m, end + t) for m, t in props])
    if len(raw) - offset < n * dt.itemsize:
        raise MapFileError(
            f"{path}: truncated: body has {len(raw) - offset} bytes, {n} splats need {n * dt.itemsize}"
        )
    arr = np.frombuffer(raw, dtype=dt, count=n, offset=offset)
    return {m: arr[m].astype(arr[m].dtype.newbyteorder("=")) for m in names}


def _decoded_columns(d: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """3DGS vertex columns (name -> [N] float32) of a `splat_formats` reader's decoded splats:
    colours to f_dc (inverse of the degree-0 activation), opacities to logits."""
    sh0 = (d["rgb"] - 0.5) / SH_C0
    o = d["opacity"]
    cols = {**{a: d["means"][:, i] for i, a in enumerate("xyz")}, **{f"f_dc_{i}": sh0[:, i] for i in range(3)},
            **{f"f_rest_{j}": d["f_rest"][:, j] for j in range(d["f_rest"].shape[1])},
            "opacity": np.log(o) - np.log1p(-o), **{f"scale_{i}": d["log_scales"][:, i] for i in range(3)},
            **{f"rot_{i}": d["quats"][:, i] for i in range(4)}}
    return {k: np.asarray(v, np.float64).astype(np.float32) for k, v in cols.items()}


_REQUIRED_PROPERTIES = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0"]


def _map_from_columns(rec: dict[str, np.ndarray], background, path, dtype, device) -> GaussianMap:
    """The GaussianMap of 3DGS vertex columns `rec` (name -> [N]), after `_values_problem`: rows
    with three equal scales and identity rotations make an isotropic map, identity rotations
    everywhere ``quats=None`` (the module docstring)."""
    names = list(rec)
    n = len(rec["x"])
    col = lambda *ms: np.stack([rec[m] for m in ms], 1).astype(np.float32)
    means = col("x", "y", "z")
    sh0 = col("f_dc_0", "f_dc_1", "f_dc_2")
    opac = rec["opacity"].astype(np.float32)
    scale_names = [m for m in ("scale_0", "scale_1", "scale_2") if m in names]
    if len(scale_names) not in (1, 3):
        raise MapFileError(f"{path}: needs scale_0 (isotropic) or scale_0..2, got {scale_names}")
    scales = col(*scale_names)
    rest_names = sorted((m for m in names if m.startswith("f_rest_")), key=lambda m: int(m[7:]))
    if [int(m[7:]) for m in rest_names] != list(range(len(rest_names))) or len(rest_names) % 3:
        raise MapFileError(f"{path}: f_rest_* properties must be f_rest_0..f_rest_(3K-1)")
    k = len(rest_names) // 3
    sh_rest = col(*rest_names).reshape(n, 3, k).transpose(0, 2, 1) if k else np.zeros((n, 0, 3), np.float32)
    quats = col("rot_0", "rot_1", "rot_2", "rot_3") if all(f"rot_{i}" in names for i in range(4)) else None
    used = [m for m in names if m in _REQUIRED_PROPERTIES or m in scale_names or m in rest_names
            or m.startswith("rot_")]
    problem = _values_problem({m: rec[m] for m in used}, background)
    if problem:
        raise MapFileError(f"{path}: {problem}")
    identity = quats is None or bool(np.all(quats == np.array([1, 0, 0, 0], np.float32)))
    if quats is not None and identity:
        quats = None
    if scales.shape[1] == 3 and identity and bool(np.all(scales == scales[:, :1])):
        scales = scales[:, :1]
    if quats is not None and scales.shape[1] == 1:
        scales = np.repeat(scales, 3, 1)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device=device, dtype=dtype)
    return GaussianMap(t(means), t(scales), t(opac), t(sh0), t(sh_rest), None if quats is None else t(quats),
                       background=background)


class GsplatFormat(str, enum.Enum):
    """The files of gsplat's exporter (`gsplat.exporter.export_splats`) and trainer."""

    PLY = "ply"  # standard 3DGS .ply (most viewers)
    SPLAT = "splat"  # antimatter15's .splat (web viewers)
    PLY_COMPRESSED = "ply_compressed"  # SuperSplat's chunked, quantised .ply
    CKPT = "ckpt"  # simple_trainer's checkpoint {"step", "splats": raw parameters}, torch.save


def gsplat_splats(gmap: GaussianMap, sh_degree: int | None = VIEWER_SH_DEGREE) -> dict[str, torch.Tensor]:
    """The map as gsplat's raw splat parameters (float32, CPU): means [N,3], scales [N,3] (log),
    quats [N,4] (w,x,y,z), opacities [N] (logit), sh0 [N,1,3], shN [N,K,3] (K of `sh_degree`)."""
    g = gmap.to("cpu", torch.float32).detach()
    n = len(g)
    quats = g.quats if g.quats is not None else torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(n, 4)
    return {"means": g.means, "scales": g.log_scales.expand(n, 3).contiguous(), "quats": quats.contiguous(),
            "opacities": g.opacity_logits, "sh0": g.sh0[:, None, :],
            "shN": padded_sh_rest(g, sh_degree).contiguous()}


def export_gsplat(gmap: GaussianMap, path: str | os.PathLike, fmt: GsplatFormat | str = GsplatFormat.PLY, *,
                  sh_degree: int | None = VIEWER_SH_DEGREE) -> None:
    """Write `gmap` in one of gsplat's formats, atomically. The file formats go through gsplat's
    own exporter, so they need gsplat (the ``gpu`` extra; InputError without it); the
    checkpoint is a plain torch file that gsplat's trainer and viewer load."""
    try:
        fmt = GsplatFormat(fmt)
    except ValueError:
        raise InputError(f"unknown gsplat format {fmt!r}; use one of {[f.value for f in GsplatFormat]}") from None
    splats = gsplat_splats(gmap, sh_degree)
    if fmt is GsplatFormat.CKPT:
        buf = io.BytesIO()
        torch.save({"step": 0, "splats": splats}, buf)
        write_bytes(path, buf.getvalue())
        return
    try:
        from gsplat.exporter import export_splats
    except ImportError:
        raise InputError(f"exporting {fmt.value} needs gsplat: pip install 'drake_riskview[gpu]' "
                         f"(or use save_ply / the {GsplatFormat.CKPT.value} format)") from None
    write_bytes(path, export_splats(**splats, format=fmt.value))


__all__ = ["PRIOR_KEYS", "SH_C0", "VIEWER_SH_DEGREE", "GaussianMap", "GsplatFormat", "export_gsplat",
           "gsplat_splats", "load_ply", "random_room_map", "rgb_to_sh0", "save_ply", "sh_rest_bands"]
