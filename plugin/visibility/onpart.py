"""Every target on the part: each planned point is tested against the part's meshes.

A target p with outward normal n is **on the part** when a ray cast from p + h·n back
along −n (h = ``PROBE_HEIGHT_MM``) meets a triangle at h ± ``tolerance_mm`` (the
cell's ``visibility.target_tolerance_mm``, 0.1 mm by default: the tessellation tolerance
the visibility tests allow at a target) whose normal is within ``max_angle_deg``
(``ON_PART_ANGLE_DEG``) of n, on one of the meshes (each mesh is probed on its own: a
part's face lying on its fixture's coincides with it). A target in the air meets nothing there (or a
surface farther down); a target inside the material meets the surface before it, or
from inside (a triangle facing away). A target on an edge between two faces, whose own
ray meets the other face first (or grazes it and is dropped), is probed again from four
points ``EDGE_OFFSET`` × the tolerance to its sides: on the part when one of them is.
Vectorised: one batch of rays for all targets (and one for those probed again)
(Embree through embreex, :mod:`.surface`: what trimesh's embreex intersector computes,
without importing trimesh; trimesh's own triangle intersector without embreex or in a
process that carries another Embree).

:func:`place_on_part` applies it to a cell: a point the input gave is an error naming
the feature, the distance and the fix; a point lrplan derived from a nominal is
re-derived on the part by the strategy's next candidate (another side of a wall, the
other opening of a bore, the lesser way), said so in the returned notes, or the feature
is taken out of the plan and listed (never a point in the air).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray
from ..errors import CellError
from ..model.cell import Cell, MeshPart

log = logging.getLogger(__name__)

PROBE_HEIGHT_MM = 1.0
ON_PART_ANGLE_DEG = 10.0
#: a target the probe finds off the part is probed again from points this fraction of the
#: tolerance to its sides (:func:`probe_points`: a target on an edge between two faces)
EDGE_OFFSET = 0.25


@dataclass(frozen=True)
class OnPart:
    """Per target: ``ok``, ``distance_mm`` to the surface along the normal (∞ when none is
    met within 2 h) and ``angle_deg`` between the met triangle's normal and the target's."""

    ok: np.ndarray
    distance_mm: FloatArray
    angle_deg: FloatArray


def surface_of(meshes: list[MeshPart]) -> object | None:
    """The rotating meshes (the part and the fixture, table frame), one
    :class:`~.surface.MeshSurface` each (trimesh's arrays and first hits without importing
    trimesh): a part's face lying on its fixture's coincides with it, and one ray query
    would meet only one of the two."""
    from .surface import MeshSurface

    parts = [m for m in meshes if m.rotating and m.n_triangles]
    if not parts:
        return None
    return [MeshSurface(m.vertices_mm, m.faces) for m in parts]


def probe_points(
    surface: object,
    points: FloatArray,
    normals: FloatArray,
    tolerance_mm: float = 0.1,
    max_angle_deg: float = ON_PART_ANGLE_DEG,
) -> OnPart:
    """Which targets lie on ``surface`` (a trimesh, or a list of them: on any) with their
    normal (see the module docstring)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    meshes = surface if isinstance(surface, list) else [] if surface is None else [surface]
    best = _on_any(meshes, p, n, tolerance_mm, max_angle_deg)
    again = np.flatnonzero(~best.ok)
    if not again.size or tolerance_mm <= 0:
        return best
    # off every mesh: probed again from four points beside it (a target on an edge, whose
    # own ray meets the neighbouring face first or grazes it, whichever of two triangles
    # met at one distance the intersector returns); on the part when one of them is
    u, v = _across(n[again])
    offsets = EDGE_OFFSET * tolerance_mm * np.concatenate([u, -u, v, -v])
    side = _on_any(meshes, np.tile(p[again], (4, 1)) + offsets, np.tile(n[again], (4, 1)),
                   tolerance_mm, max_angle_deg)
    ok4 = side.ok.reshape(4, again.size)
    found = ok4.any(axis=0)
    if not found.any():
        return best
    pick = np.where(ok4, side.distance_mm.reshape(4, -1), np.inf).argmin(axis=0)[found]
    idx, cols = again[found], np.flatnonzero(found)
    ok, dist, angle = best.ok.copy(), best.distance_mm.copy(), best.angle_deg.copy()
    ok[idx] = True
    dist[idx] = side.distance_mm.reshape(4, -1)[pick, cols]
    angle[idx] = side.angle_deg.reshape(4, -1)[pick, cols]
    return OnPart(ok, dist, angle)


def _on_any(meshes: list[Any], p: FloatArray, n: FloatArray, tolerance_mm: float,
            max_angle_deg: float) -> OnPart:
    """Each target's probe on each mesh: on the part when on one; else the nearest miss."""
    best = OnPart(np.zeros(len(p), dtype=bool), np.full(len(p), np.inf), np.full(len(p), 180.0))
    for mesh in meshes:
        res = _probe_one(mesh, p, n, tolerance_mm, max_angle_deg)
        better = (res.ok & ~best.ok) | ((res.ok == best.ok) & (res.distance_mm < best.distance_mm))
        best = OnPart(best.ok | res.ok, np.where(better, res.distance_mm, best.distance_mm),
                      np.where(better, res.angle_deg, best.angle_deg))
    return best


def _first_hits(mesh: Any, origins: FloatArray, directions: FloatArray, reach: float
                ) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
    """(locations, ray index, triangle index) of each ray's first hit on ``mesh`` (a
    MeshSurface or a trimesh; ``reach``: the caller keeps hits within it only, and a large
    MeshSurface casts on its triangles near the rays only): Embree through embreex (a
    MeshSurface's own, or trimesh's default intersector), except in a process that already
    carries another Embree (a host such as Debian's Blender,
    :func:`lrplan.visibility.raycast.foreign_embree`), where
    embreex's calls would bind to that library and crash: there trimesh's own triangle
    intersector."""
    from .raycast import embree_available, foreign_embree
    from .surface import MeshSurface

    native = foreign_embree() is None and embree_available()
    if isinstance(mesh, MeshSurface) and native:
        return mesh.first_hits(origins, directions, reach)
    if isinstance(mesh, MeshSurface):
        import trimesh

        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    if native:
        ray = mesh.ray
    else:
        from trimesh.ray.ray_triangle import RayMeshIntersector

        ray = RayMeshIntersector(mesh)
    locs, rays, tris = ray.intersects_location(origins, directions, multiple_hits=False)
    return locs, rays, tris


def _across(n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit directions (k, 3) across each unit normal, perpendicular to it and to each other."""
    ref = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(n, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


def _probe_one(surface: object, p: FloatArray, n: FloatArray, tolerance_mm: float,
               max_angle_deg: float) -> OnPart:
    from .surface import MeshSurface

    dist = np.full(len(p), np.inf)
    angle = np.full(len(p), 180.0)
    ok = np.zeros(len(p), dtype=bool)
    if len(p):
        origins = p + PROBE_HEIGHT_MM * n
        locs, rays, tris = _first_hits(surface, origins, -n, 2 * PROBE_HEIGHT_MM)
        locs = np.asarray(locs, dtype=np.float64).reshape(-1, 3)  # trimesh's own gives (0,) for no hit
        rays, tris = np.asarray(rays, dtype=np.int64), np.asarray(tris, dtype=np.int64)
        t = np.linalg.norm(locs - origins[rays], axis=1)
        near = t <= 2 * PROBE_HEIGHT_MM
        rays, t, tris = rays[near], t[near], tris[near]
        dist[rays] = np.abs(t - PROBE_HEIGHT_MM)
        normals = (surface.normals_of(tris) if isinstance(surface, MeshSurface)  # a few of its faces
                   else surface.face_normals[tris])  # type: ignore[attr-defined]
        cos = np.einsum("ij,ij->i", normals, n[rays])
        angle[rays] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        ok = (dist <= tolerance_mm) & (angle <= max_angle_deg)
    return OnPart(ok, dist, angle)


def face_normals_near(surface: object | None, point: FloatArray, along: FloatArray | None = None,
                      within_mm: float = 0.05, distinct_deg: float = 5.0) -> FloatArray:
    """The outward normals (K, 3) of the faces of ``surface`` (a trimesh or a list of them)
    that pass within ``within_mm`` of ``point``, distinct by ``distinct_deg``; with ``along``
    only faces that contain that direction (a line lying on them). Largest face area first,
    so a line on one face gives that face, an edge its two faces. Empty without a surface."""
    from trimesh.triangles import closest_point

    p = np.asarray(point, dtype=np.float64).reshape(3)
    found: list[tuple[float, FloatArray]] = []
    meshes: list[Any] = surface if isinstance(surface, list) else [] if surface is None else [surface]
    for mesh in meshes:
        tri = np.asarray(mesh.triangles, dtype=np.float64)
        lo, hi = tri.min(axis=1) - within_mm, tri.max(axis=1) + within_mm
        idx = np.flatnonzero(np.all((lo <= p) & (p <= hi), axis=1))
        if not len(idx):
            continue
        cp = closest_point(tri[idx], np.repeat(p[None], len(idx), axis=0))
        idx = idx[np.linalg.norm(cp - p, axis=1) <= within_mm]
        normals = np.asarray(mesh.face_normals, dtype=np.float64)[idx]
        areas = np.asarray(mesh.area_faces, dtype=np.float64)[idx]
        if along is not None:
            a = np.asarray(along, dtype=np.float64) / np.linalg.norm(along)
            flat = np.abs(normals @ a) <= np.sin(np.radians(distinct_deg))
            normals, areas = normals[flat], areas[flat]
        found += list(zip(areas.tolist(), normals, strict=True))
    out: list[FloatArray] = []
    cos = np.cos(np.radians(distinct_deg))
    for _, n in sorted(found, key=lambda x: -x[0]):
        if all(float(n @ m) < cos for m in out):
            out.append(n)
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def keep_filter(
    surface: object | None, tolerance_mm: float = 0.1
) -> Callable[[FloatArray, FloatArray], np.ndarray] | None:
    """The strategy's ``keep``: a mask of the targets on ``surface`` (None: no surface)."""
    if surface is None:
        return None
    return lambda p, n: probe_points(surface, p, n, tolerance_mm).ok


def _describe(res: OnPart, k: int) -> str:
    if not np.isfinite(res.distance_mm[k]):
        return f"no surface within {2 * PROBE_HEIGHT_MM:g} mm along its normal (in the air)"
    if res.distance_mm[k] > 0 and res.angle_deg[k] > 90:
        return "inside the material (the surface met faces away)"
    return (
        f"{res.distance_mm[k]:.3f} mm from the surface along its normal, surface normal "
        f"{res.angle_deg[k]:.1f}° off"
    )


def place_on_part(cell: Cell) -> list[str]:
    """Check every target of ``cell`` against its rotating meshes (in place).

    A given point off the part raises CellError naming the feature, the point, the
    distance and the fix. A derived feature (``Feature.derived``) off the part is
    re-derived by the strategy on the part, or taken out of the features (with its
    characteristics' references kept in ``cell.left_out``). Returns the notes (what moved).
    """
    from ..model.nominals import DerivationOptions
    from ..model.strategy import choose

    surface = surface_of(cell.meshes)
    if surface is None or not cell.features:
        return []
    tol = float(cell.visibility.target_tolerance_mm)
    pts = np.concatenate([f.points_mm for f in cell.features])
    nrm = np.concatenate([f.normals for f in cell.features])
    res = probe_points(surface, pts, nrm, tol)
    ends = np.cumsum([len(f.points_mm) for f in cell.features])
    notes: list[str] = []
    keep, dropped = [], []
    for f, ok, start in zip(
        cell.features,
        np.split(res.ok, ends[:-1]),
        ends - [len(f.points_mm) for f in cell.features],
        strict=True,
    ):
        if ok.all():
            keep.append(f)
            continue
        k = int(start + np.flatnonzero(~ok)[0])
        if (not f.derived or f.nominal is None) and not cell.visibility.points_on_part:
            notes.append(
                f"feature {f.name!r}: point {k - start + 1} is not on the part: {_describe(res, k)} "
                "(visibility.points_on_part is false: planned as given)"
            )
            keep.append(f)
            continue
        if not f.derived or f.nominal is None:
            where = np.round(pts[k], 3).tolist()
            raise CellError(
                f"point {k - start + 1} {where} is not on the part: {_describe(res, k)}",
                where=f"{cell.source or cell.name}: feature {f.name!r}",
                hint=f"move the point onto the part surface (within {tol:g} mm, normal within "
                f"{ON_PART_ANGLE_DEG:g}°), fix its normal, or omit the points to derive them "
                "from the nominal",
            )
        o = DerivationOptions(max_incidence_deg=float(f.max_incidence_deg))
        chosen = choose(f.nominal, o, keep_filter(surface, tol))
        if chosen is None:
            dropped.append(f.name)
            cell.left_out.append(("feature", f.name, "no hit pattern of its strategy lies on the part"))
            notes.append(f"feature {f.name!r}: no hit pattern lies on the part; left out of the plan")
            continue
        f.kind, f.points_mm, f.normals = chosen.kind, chosen.points, chosen.normals
        what = f" as its {chosen.measured_as} ({chosen.why})" if chosen.measured_as else ""
        notes.append(
            f"feature {f.name!r}: derived points were {_describe(res, k)}; moved onto the part{what}"
        )
        keep.append(f)
    cell.features = keep
    if dropped:
        leave_out_features(cell, dropped)
    for note in notes:
        log.warning("%s: %s", cell.source or cell.name, note)
    return notes


def leave_out_features(cell: Cell, names: list[str]) -> None:
    """Take the characteristics, datums and datum frames that rest on the features ``names``
    (already out of ``cell.features``) out of the cell, each listed in ``cell.left_out``."""
    gone = set(names)
    labels = {d.label for d in cell.datums if gone & set(d.features)}
    for d in cell.datums:
        if d.label in labels:
            cell.left_out.append(
                (
                    "datum",
                    d.label,
                    f"on feature(s) {', '.join(sorted(gone & set(d.features)))} left out of the plan",
                )
            )
    cell.datums = [d for d in cell.datums if d.label not in labels]
    frames = {fr.id for fr in cell.datum_frames if labels & {r.datum for r in fr.datums}}
    for fid in sorted(frames):
        cell.left_out.append(("datum reference frame", fid, "a datum in it was left out"))
    cell.datum_frames = [fr for fr in cell.datum_frames if fr.id not in frames]
    kept = []
    for ch in cell.characteristics:
        on = sorted(gone & set(ch.features))
        if on or ch.datum_frame in frames:
            why = (
                f"on feature(s) {', '.join(on)} left out of the plan"
                if on
                else f"its datum reference frame {ch.datum_frame} was left out"
            )
            cell.left_out.append(("characteristic", ch.name, why))
        else:
            kept.append(ch)
    cell.characteristics = kept


#: a runout is controlled about a datum axis (ASME Y14.5); a runout characteristic whose
#: source gives no datum reference frame cannot be evaluated, and every output says so by name
RUNOUTS = ("CircularRunout", "TotalRunout")
RUNOUT_WITHOUT_DATUM = "RUNOUT_WITHOUT_DATUM"


def left_out_stats(cell: Cell, moved: list[str], unreached: set[str] | None = None) -> dict[str, object]:
    """The program statistics that say what the plan does not carry (``left_out``: what, id,
    reason; always present, maybe empty), which characteristics are not evaluable (on the
    ``unreached`` features) and which derived points were moved onto the part."""
    out: dict[str, object] = {"left_out": [{"what": w, "id": i, "reason": r} for w, i, r in cell.left_out]}
    gone = unreached or set()
    out["not_evaluable"] = [{"characteristic": ch.name, "reason": "not evaluable: features "
                             + ", ".join(n for n in ch.features if n in gone) + " unreached"}
                            for ch in cell.characteristics if gone & set(ch.features)]
    for ch in cell.characteristics:
        if ch.kind in RUNOUTS and ch.datum_frame is None:
            log.warning("%s: characteristic %r (%s) has no datum reference frame: %s",
                        cell.source or cell.name, ch.name, ch.kind, RUNOUT_WITHOUT_DATUM)
            out["not_evaluable"].append(  # type: ignore[attr-defined]
                {"characteristic": ch.name, "reason": f"not evaluable: {RUNOUT_WITHOUT_DATUM} (the source "
                 "gives this runout no datum reference frame; a runout is evaluated about a datum axis)"})
    if cell.qif_sources:
        out["qif_sources"] = [{"file": f, "qpid": q, "id_max": m} for f, q, m in cell.qif_sources]
    if moved:
        out["moved_onto_part"] = list(moved)  # derived points moved onto the part or to a pattern seen
    return out
