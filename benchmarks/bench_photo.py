#!/usr/bin/env python3
"""Benchmark: the photo-hull methods (voxel_coloring, space_carving, gvc) against the visual hull.

Run by hand, prints Markdown tables:

    python benchmarks/bench_photo.py [--part quality|sweep|speed|real|all] [--repeats 3]

Parts
- quality: synthetic scenes bowl (layout oblique), pair and concave (ring), 8 cameras at 320x240,
  truth and reconstruction at 48 and 96 voxels along the longest edge, default consistency (stddev):
  IoU / precision / recall against the truth occupancy, colour MAE (below), median ms of carve + photo.
- sweep: bowl at 64, gvc and space_carving, every consistency test at 0.5x, 1x, 2x its default
  threshold (photo_threshold for stddev and r_consistent, f_threshold for ftest).
- speed: person (ring), 8 cameras at 640x480, reconstruction at 64, 128, 256: median ms of the photo
  stage and of the whole reconstruct() call over --repeats runs, rounds, voxels tested and the median
  of each entry of the photo method's own timing breakdown.
- real: Middlebury dinoSparseRing / templeSparseRing (import_middlebury) and the squirrel turntable
  (import_viff, the working volume of test/test_importers.py) from --data, if present (skipped
  otherwise), at --real-res: per-view re-projection IoU (mean, min) against the capture's masks.

Colour MAE (8-bit units, mean over R, G, B and over voxels). Reference colour of a result surface
voxel that is truth-occupied: project its centre into every camera (Camera.pixel_of); a camera counts
when the truth mask is foreground at that pixel AND the voxel is within 1.5 voxel edges of the truth
surface seen there, i.e. |z_cam(voxel) - z_truth(pixel)| <= 1.5 s, where z_truth is a z-buffer of the
truth surface voxel centres splatted as squares of their projected size (so voxels hidden from that
camera, and voxels floating in front of the true surface such as a filled bowl, do not count). The
reference is the per-channel median of the input image pixels over the counting cameras; voxels with
no counting camera are left out ("ref %" = share of the result's surface voxels that have a reference).
The synthetic surfaces are Lambertian with a solid texture, so the reference is view-independent
up to image noise (sigma 2) and texture inside a pixel.

PNG contact sheets (an input view and three renders of the coloured surface) go to --out
(benchmarks/out/, which gets a `.gitignore` of `*` so nothing in it is picked up by git).
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numba
import numpy as np

from voxel_carving_ros.capture import Capture, load_truth, write_rgb
from voxel_carving_ros.carving.voxel_coloring import OrdinalVisibilityError
from voxel_carving_ros.grid import surface_indices
from voxel_carving_ros.metrics import compare, resample
from voxel_carving_ros.params import CONSISTENCY_TESTS, METHODS, CarverParams
from voxel_carving_ros.pipeline import Reconstructor
from voxel_carving_ros.preview import contact_sheet, estimate_up
from voxel_carving_ros.reproject import reproject_mask, silhouette_iou
from voxel_carving_ros.synth import synthesize

QUALITY_SCENES = (("bowl", "oblique"), ("pair", "ring"), ("concave", "ring"))
# working volume of the squirrel set (it ships none): the one test/test_importers.py uses
SQUIRREL_VOLUME = ((-8.0, -12.5, -3.0), (8.0, 12.5, 25.5))
ERRORS: list[tuple[str, str]] = []  # (what, traceback), printed at the end


# --- helpers ------------------------------------------------------------------------------------
def load_frame(folder: Path):
    cap = Capture(folder)
    frame = cap.frames[0]
    images = {c: cap.image(c, frame) for c in cap.rig.names}
    masks = {c: cap.mask(c, frame) for c in cap.rig.names}
    return cap, frame, images, masks


def run_method(rig, params: CarverParams, images, masks, repeats: int):
    """(last Reconstruction, list of per-run dicts: total / carve / photo seconds, same occupancy every run).

    Raises OrdinalVisibilityError from the constructor (voxel_coloring on a surrounding rig)."""
    rec = Reconstructor(rig, params)
    rec.warmup()
    runs, first, same = [], None, True
    r = None
    for _ in range(repeats):
        t = time.perf_counter()
        r = rec.reconstruct(images, masks)
        total = time.perf_counter() - t
        runs.append({"total": total, **r.timings,
                     "breakdown": dict(r.photo.timings) if r.photo is not None else {}})
        if first is None:
            first = r.occupancy.copy()
        elif not np.array_equal(first, r.occupancy):
            same = False
    return r, runs, same


def med(runs, key):
    vals = [run.get(key, 0.0) for run in runs]
    return statistics.median(vals)


def fmt_ms(sec):
    return f"{sec * 1e3:.1f}" if sec < 10 else f"{sec * 1e3:.0f}"


def record_error(what: str) -> str:
    ERRORS.append((what, traceback.format_exc()))
    return f"error ({sys.exc_info()[0].__name__})"


def table(header, rows):
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for row in rows:
        print("| " + " | ".join(str(v) for v in row) + " |")
    print()


def truth_depth(cam, points, s):
    """z-buffer (h, w) of points (N, 3) splatted as squares of half-width ceil(0.5 s f / z) pixels."""
    zbuf = np.full((cam.height, cam.width), np.inf)
    uv, z = cam.project(points)
    ok = (z > 1e-9) & np.all(np.isfinite(uv), axis=1)
    uv, z = uv[ok], z[ok]
    col = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    row = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    rad = np.ceil(0.5 * s * cam.K[0, 0] / z).astype(np.int64)
    for r in np.unique(rad):
        sel = rad == r
        c0, r0, zz = col[sel], row[sel], z[sel]
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                cc, rr = c0 + dx, r0 + dy
                inside = (cc >= 0) & (cc < cam.width) & (rr >= 0) & (rr < cam.height)
                np.minimum.at(zbuf, (rr[inside], cc[inside]), zz[inside])
    return zbuf


def colour_mae(r, rig, images, masks, truth_occ, ctx):
    """(MAE, share of surface voxels with a reference colour); see the module docstring."""
    ijk = r.surface()
    if r.surface_rgb is None or not len(ijk):
        return float("nan"), 0.0
    s = r.grid.voxel_size
    keep = truth_occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] > 0
    pts = r.grid.centres(ijk[keep])
    rgb = r.surface_rgb[keep].astype(np.float64)
    samples = np.full((len(rig.cameras), len(pts), 3), np.nan)
    if "zbufs" not in ctx:  # truth z-buffers, once per capture and grid
        tpts = r.grid.centres(surface_indices(truth_occ))
        ctx["zbufs"] = [truth_depth(cam, tpts, s) for cam in rig.cameras]
    for ci, cam in enumerate(rig.cameras):
        col, row, inside = cam.pixel_of(pts)
        _, z = cam.project(pts)
        ok = inside.copy()
        idx = np.flatnonzero(ok)
        ok[idx] = masks[cam.name][row[idx], col[idx]] > 127
        idx = np.flatnonzero(ok)
        ok[idx] = np.abs(z[idx] - ctx["zbufs"][ci][row[idx], col[idx]]) <= 1.5 * s
        idx = np.flatnonzero(ok)
        samples[ci, idx] = images[cam.name][row[idx], col[idx]]
    has = np.isfinite(samples[:, :, 0]).any(axis=0)
    if not has.any():
        return float("nan"), 0.0
    ref = np.nanmedian(samples[:, has], axis=0)
    return float(np.abs(rgb[has] - ref).mean()), float(has.sum()) / len(ijk)


def write_sheet(out: Path, name: str, r, cap, image) -> Path:
    xyz, rgb = r.points("surface")
    sheet = contact_sheet(xyz, rgb, r.grid, image, up=estimate_up(cap.rig.cameras))
    path = out / f"{name}.png"
    write_rgb(path, sheet)
    return path


# --- parts --------------------------------------------------------------------------------------
def part_quality(args, tmp: Path, written: list):
    print("## Quality (8 cameras, 320x240, consistency stddev at its default "
          f"photo_threshold {CarverParams().photo_threshold:g}; median of {args.timing_repeats} runs)\n")
    odd = []
    for scene, layout in QUALITY_SCENES:
        for res in args.quality_res:
            folder = synthesize(scene, tmp / f"q_{scene}_{res}", n_cameras=8, size=(320, 240), layout=layout,
                                resolution=res)
            cap, frame, images, masks = load_frame(folder)
            truth_occ, truth_grid, _ = load_truth(folder / "truth" / f"{frame}.npz")
            print(f"### {scene} ({layout}), {res} voxels along the longest edge\n")
            rows, ctx = [], {}
            for m in METHODS:
                p = CarverParams(method=m, resolution=res, silhouettes="masks", consistency="stddev")
                try:
                    r, runs, same = run_method(cap.rig, p, images, masks, args.timing_repeats)
                except OrdinalVisibilityError:
                    rows.append([m] + ["n/a (rig)"] * 7)
                    continue
                except Exception:
                    rows.append([m] + [record_error(f"quality {scene} {res} {m}")] + [""] * 6)
                    continue
                truth = resample(truth_occ, truth_grid, r.grid)
                q = compare(r.occupancy, truth)
                mae, cover = colour_mae(r, cap.rig, images, masks, truth, ctx)
                ms = statistics.median([run["carve"] + run.get("photo", 0.0) for run in runs])
                rows.append([m, f"{q['iou']:.3f}", f"{q['precision']:.3f}", f"{q['recall']:.3f}",
                             f"{mae:.1f}", f"{100 * cover:.0f}", fmt_ms(ms), f"{int(r.occupancy.sum()):,d}"])
                if q["recall"] < 0.97:
                    odd.append(f"{scene}@{res} {m}: recall {q['recall']:.3f} < 0.97")
                if not same:
                    odd.append(f"{scene}@{res} {m}: occupancy differs between repeated runs")
                if scene == "bowl":
                    written.append(write_sheet(args.out, f"bowl_{res}_{m}", r, cap, images[cap.rig.names[0]]))
            table(["method", "IoU", "precision", "recall", "colour MAE", "ref %", "ms (carve + photo)",
                   "occupied"], rows)
    print("visual_hull's ms is the silhouette carve only (its colouring stage is not counted).\n")
    if odd:
        print("Flags: " + "; ".join(odd) + "\n")


def part_sweep(args, tmp: Path):
    res = args.sweep_res
    d = CarverParams()
    print(f"## Threshold sweep (bowl, oblique, 8 cameras 320x240, {res} voxels; IoU / precision / recall)\n")
    folder = synthesize("bowl", tmp / f"s_bowl_{res}", n_cameras=8, size=(320, 240), layout="oblique",
                        resolution=res)
    cap, frame, images, masks = load_frame(folder)
    truth_occ, truth_grid, _ = load_truth(folder / "truth" / f"{frame}.npz")
    factors = (0.5, 1.0, 2.0)
    for m in ("gvc", "space_carving"):
        rows = []
        for test in CONSISTENCY_TESTS:
            key, default = ("f_threshold", d.f_threshold) if test == "ftest" else ("photo_threshold", d.photo_threshold)
            row = [test, f"{key} {default:g}"]
            for k in factors:
                p = CarverParams(method=m, resolution=res, silhouettes="masks", consistency=test,
                                 **{key: default * k})
                try:
                    r, _, _ = run_method(cap.rig, p, images, masks, 1)
                    q = compare(r.occupancy, resample(truth_occ, truth_grid, r.grid))
                    row.append(f"{q['iou']:.3f} / {q['precision']:.3f} / {q['recall']:.3f}")
                except Exception:
                    row.append(record_error(f"sweep {m} {test} x{k}"))
            rows.append(row)
        print(f"### {m}\n")
        table(["test", "default"] + [f"{k:g}x" for k in factors], rows)


def part_speed(args, tmp: Path):
    print(f"## Speed (person, ring, 8 cameras 640x480; median of {args.repeats} runs, ms)\n")
    folder = synthesize("person", tmp / "speed_person", n_cameras=8, size=(640, 480), layout="ring", resolution=64)
    cap, frame, images, masks = load_frame(folder)
    rows = []
    for res in args.speed_res:
        for m in ("visual_hull", "space_carving", "gvc"):
            p = CarverParams(method=m, resolution=res, silhouettes="masks")
            try:
                r, runs, _ = run_method(cap.rig, p, images, masks, args.repeats)
            except Exception:
                rows.append([f"{res}^3", m, record_error(f"speed {res} {m}")] + [""] * 5)
                continue
            photo = fmt_ms(med(runs, "photo")) if r.photo is not None else "-"
            if r.photo is not None:
                keys = runs[-1]["breakdown"].keys()
                bd = ", ".join(f"{k} {fmt_ms(statistics.median([run['breakdown'].get(k, 0.0) for run in runs]))}"
                               for k in keys)
                rounds, tested = str(r.photo.rounds), f"{r.photo.tested:,d}"
            else:
                bd = f"carve {fmt_ms(med(runs, 'carve'))}, colour {fmt_ms(med(runs, 'colour'))}"
                rounds = tested = "-"
            rows.append([f"{res}^3", m, photo, fmt_ms(med(runs, "total")), rounds, tested, bd])
    table(["grid", "method", "photo ms", "reconstruct() ms", "rounds", "voxels tested", "breakdown (ms)"], rows)
    print("rounds: space_carving = plane-sweep rounds (its final GVC check's iterations not counted), "
          "gvc = carve iterations; voxels tested include space_carving's final check.\n")


def real_sets(data: Path, tmp: Path):
    """(name, capture folder or None, note) for each real data set."""
    from voxel_carving_ros.importers import import_middlebury, import_viff

    for name, thr in (("middlebury_dinoSparseRing", 0.19), ("middlebury_templeSparseRing", 0.3)):
        src = data / name
        if not src.is_dir():
            yield name, None, "not present"
            continue
        try:
            out = import_middlebury(src, tmp / name, pad=0.1, masks=True, good_only=False, threshold=thr)
            yield name, out, f"import_middlebury, threshold {thr}"
        except Exception:
            yield name, None, record_error(f"import {name}")
    name = "kaiwolf_squirrel_36view"
    src = data / name
    if not src.is_dir():
        yield name, None, "not present"
        return
    try:
        out = import_viff(src, tmp / name, SQUIRREL_VOLUME)
        yield name, out, f"import_viff, V >= 30, volume {SQUIRREL_VOLUME}"
    except Exception:
        yield name, None, record_error(f"import {name}")


def part_real(args, tmp: Path, written: list):
    res = args.real_res
    print(f"## Real data ({args.data}, silhouettes masks, {res} voxels; per-view re-projection IoU; "
          f"median of {args.timing_repeats} runs)\n")
    if not args.data.is_dir():
        print(f"{args.data} not found: skipped.\n")
        return
    rows, notes = [], []
    for name, folder, note in real_sets(args.data, tmp):
        if folder is None:
            rows.append([name, "-", note, "", "", ""])
            continue
        cap, frame, images, masks = load_frame(folder)
        notes.append(f"{name}: {note}, {len(cap.rig.cameras)} views "
                     f"{cap.rig.cameras[0].width}x{cap.rig.cameras[0].height}")
        for m in METHODS:
            p = CarverParams(method=m, resolution=res, silhouettes="masks")
            try:
                r, runs, _ = run_method(cap.rig, p, images, masks, args.timing_repeats)
            except OrdinalVisibilityError as e:
                rows.append([name, m, "n/a (rig: refused)", "", "", ""])
                notes.append(f"{name} voxel_coloring: {str(e).split(':')[2].split(',')[0].strip()}")
                continue
            except Exception:
                rows.append([name, m, record_error(f"real {name} {m}"), "", "", ""])
                continue
            ious = np.array([silhouette_iou(reproject_mask(r.occupancy, r.grid, cam), cap.mask(cam.name, frame) > 127)
                             for cam in cap.rig.cameras])
            rows.append([name, m, f"{ious.mean():.3f}", f"{ious.min():.3f}", fmt_ms(med(runs, "total")),
                         f"{int(r.occupancy.sum()):,d}"])
            written.append(write_sheet(args.out, f"{name}_{m}", r, cap, images[cap.rig.names[0]]))
    table(["data set", "method", "IoU mean", "IoU min", "reconstruct() ms", "occupied"], rows)
    for n in notes:
        print(f"- {n}")
    print()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", default="all", choices=("quality", "sweep", "speed", "real", "all"))
    ap.add_argument("--repeats", type=int, default=3, help="runs per speed measurement")
    ap.add_argument("--timing-repeats", type=int, default=3, help="runs per quality / real timing")
    ap.add_argument("--quality-res", type=int, nargs="+", default=[48, 96])
    ap.add_argument("--sweep-res", type=int, default=64)
    ap.add_argument("--speed-res", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--real-res", type=int, default=96)
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    ap.add_argument("--keep-tmp", action="store_true", help="keep the synthesized / imported captures")
    args = ap.parse_args()

    print(f"# bench_photo ({args.part})\n")
    print(f"machine: {os.cpu_count()} CPUs ({platform.machine()}, {platform.processor() or 'unknown cpu'}), "
          f"numba {numba.__version__} threads {numba.get_num_threads()} "
          f"(NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'unset')}), python {platform.python_version()}, "
          f"numpy {np.__version__}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    ignore = args.out / ".gitignore"
    if not ignore.exists():
        ignore.write_text("*\n")
    tmp = Path(tempfile.mkdtemp(prefix="bench_photo_"))
    written: list[Path] = []
    t0 = time.perf_counter()
    try:
        parts = ("quality", "sweep", "speed", "real") if args.part == "all" else (args.part,)
        for part in parts:
            t = time.perf_counter()
            if part == "quality":
                part_quality(args, tmp, written)
            elif part == "sweep":
                part_sweep(args, tmp)
            elif part == "speed":
                part_speed(args, tmp)
            else:
                part_real(args, tmp, written)
            print(f"({part}: {time.perf_counter() - t:.0f} s)\n", flush=True)
    finally:
        if args.keep_tmp:
            print(f"captures kept in {tmp}")
        else:
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    if written:
        print("PNG renders:\n" + "\n".join(f"- {p}" for p in written) + "\n")
    if ERRORS:
        print("## Errors\n")
        for what, tb in ERRORS:
            print(f"### {what}\n\n```\n{tb}```\n")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
