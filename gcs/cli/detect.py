"""``gcs detect``: find ring patterns in images, image folders, videos and live cameras.

Files given in order are one tracked sequence; a camera URL (``v4l2:/dev/video0?...``,
``sim://HOST:PORT``; gcs.onboard.camera_source) is read live until ``--frames`` frames or
Ctrl-C.  ``--json`` prints one object per frame and line:
``{"source", "frame", "elapsed_ms", "detections": [{"id", "position", "normal", "pixel", "axes",
"roundness", "quality"}]}`` (positions in metres in the camera optical frame, x right, y down,
z forward; ``elapsed_ms`` is the detector's own time for the frame, without decoding).
A bad input (unreadable file, not an image, size not matching the calibration, corrupt video
frame, empty folder) prints one ``error:`` line naming it on stderr, the tracker restarts on the
next good frame, and the exit code is 2 at the end.
"""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli.common import EXIT_USAGE, console, err_console, print_json


def register(root: typer.Typer) -> None:
    root.command(
        "detect", help="Find ring patterns (position, normal, ID) in images, videos or cameras."
    )(detect)


LIVE_SCHEMES = ("v4l2:", "sim://")


def _live_frames(url: str, frames: int):
    """vision.frames.ImageFrame items read from the camera at ``url`` (``frames`` = 0: until
    Ctrl-C); a camera that stops raises LinkError (one line, exit 1)."""
    from gcs.clock import WallClock
    from gcs.onboard.camera_source import open_camera
    from gcs.vision.frames import ImageFrame

    cam = open_camera(url, WallClock())
    try:
        n = 0
        while frames == 0 or n < frames:
            f = cam.read()
            if f is None:
                if getattr(cam, "ended", True):
                    return
                continue  # a dropped frame
            n += 1
            yield ImageFrame(url, f.seq, f.gray)
    except KeyboardInterrupt:
        return
    finally:
        cam.close()


def write_detection_overlay(img, dets, camera, geometry, out: Path) -> None:
    """``img`` (grey) with each detection's outer ring (red, through the camera model) and its ID
    and position (green) as a PNG at ``out`` (``gcs detect --annotate``, ``gcs camera test``)."""
    import cv2
    import numpy as np

    vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    phi = np.linspace(0, 2 * np.pi, 73)
    r = 0.5 * geometry.outer_diameter_m
    for d in dets:
        c = np.array(d.position_m)
        n = np.array(d.normal)
        ex = np.cross(n, [0.0, 1.0, 0.0])
        if np.linalg.norm(ex) < 1e-6:
            ex = np.cross(n, [1.0, 0.0, 0.0])
        ex /= np.linalg.norm(ex)
        ey = np.cross(n, ex)
        pts = c + r * (np.cos(phi)[:, None] * ex + np.sin(phi)[:, None] * ey)
        px = camera.project(pts)
        cv2.polylines(
            vis, [np.round(px * 4).astype(np.int32)], True, (0, 0, 255), 1, cv2.LINE_AA, shift=2
        )
        u, v = d.pixel
        label = f"id {d.pattern_id}" if d.pattern_id is not None else "no id"
        text = f"{label} ({c[0]:.2f},{c[1]:.2f},{c[2]:.2f}) m"
        cv2.putText(
            vis,
            text,
            (int(u) + 5, int(v) - 5),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 255, 0),
            1,
            cv2.LINE_AA,
        )
    if not cv2.imwrite(str(out), vis):
        from gcs.errors import UsageError

        raise UsageError(f"{out}: cannot write the PNG")


def detect(
    files: list[str] = typer.Argument(
        ...,
        help="Images, image folders or videos (one sequence), or one camera URL (v4l2:/dev/"
        "video0?width=640&height=480&fps=30&format=GREY, sim://HOST:PORT).",
    ),
    camera: Path = typer.Option(..., "--camera", help="Camera calibration (ROS camera_info YAML)."),
    outer_diameter: float = typer.Option(..., "--outer-diameter", help="Pattern d_o [m]."),
    inner_diameter: float | None = typer.Option(
        None, "--inner-diameter", help="Pattern d_i [m] (default d_o * 50/122)."
    ),
    patterns: int = typer.Option(1, "--patterns", help="Patterns to look for (0 = all)."),
    json_out: bool = typer.Option(False, "--json", help="JSON lines on stdout, one per frame."),
    annotate: Path | None = typer.Option(
        None, "--annotate", help="Write annotated frames (PNG) into this folder."
    ),
    frames: int = typer.Option(
        0, "--frames", help="Camera URL: stop after this many frames (0 = until Ctrl-C)."
    ),
) -> None:
    from gcs.errors import UsageError
    from gcs.vision.camera import CameraModel
    from gcs.vision.detector import RingDetector
    from gcs.vision.frames import BadInput, iter_frames
    from gcs.vision.pattern import PatternGeometry

    if patterns < 0:
        raise UsageError(f"--patterns: must be >= 0, got {patterns}")
    if frames < 0:
        raise UsageError(f"--frames: must be >= 0, got {frames}")
    urls = [f for f in files if f.startswith(LIVE_SCHEMES)]
    if urls and len(files) > 1:
        raise UsageError(f"{urls[0]}: a camera URL must be the only input")
    cam = CameraModel.load(camera)
    try:
        geo = PatternGeometry(outer_diameter, inner_diameter)
    except ValueError as e:
        raise UsageError(f"--outer-diameter/--inner-diameter: {e}") from e
    if annotate is not None:
        try:
            annotate.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UsageError(f"{annotate}: cannot create folder: {e.strerror}") from e
    det = RingDetector(cam, geo, max_patterns=None if patterns == 0 else patterns)
    bad = 0
    source = _live_frames(urls[0], frames) if urls else iter_frames([Path(f) for f in files])
    for item in source:
        if isinstance(item, BadInput):
            bad += 1
            err_console.print(
                f"[bold red]error:[/] {item.message}", highlight=False, soft_wrap=True
            )
            det.reset()
            continue
        g = item.gray
        if g.shape != (cam.height, cam.width):
            bad += 1
            err_console.print(
                f"[bold red]error:[/] {item.source}: image is {g.shape[1]}x{g.shape[0]} but the "
                f"camera calibration {camera} is {cam.width}x{cam.height}",
                highlight=False,
                soft_wrap=True,
            )
            det.reset()
            continue
        dets = det.detect(g)
        if json_out:
            print_json(
                {
                    "source": item.source,
                    "frame": item.index,
                    "elapsed_ms": round(det.last_elapsed_ms, 4),
                    "detections": [
                        {
                            "id": d.pattern_id,
                            "position": [round(x, 5) for x in d.position_m],
                            "normal": [round(x, 5) for x in d.normal],
                            "pixel": [round(x, 3) for x in d.pixel],
                            "axes": [round(x, 3) for x in d.axes_px],
                            "roundness": round(d.roundness, 4),
                            "quality": round(d.quality, 3),
                        }
                        for d in dets
                    ],
                }
            )
        else:
            parts = [
                f"id {d.pattern_id if d.pattern_id is not None else '-'} at "
                f"({d.position_m[0]:+.3f}, {d.position_m[1]:+.3f}, {d.position_m[2]:+.3f}) m"
                for d in dets
            ]
            console.print(
                f"{item.source} [{item.index}] {det.last_elapsed_ms:.3f} ms: "
                + ("; ".join(parts) if parts else "no pattern"),
                highlight=False,
                soft_wrap=True,
            )
        if annotate is not None:
            name = f"{Path(item.source).stem}_{item.index:05d}.png"
            write_detection_overlay(g, dets, cam, geo, annotate / name)
    _fast_exit(EXIT_USAGE if bad else 0)
    if bad:
        raise typer.Exit(EXIT_USAGE)


def _fast_exit(code: int) -> None:
    """End the process now when run as the ``gcs`` console script: the interpreter's own
    teardown (numba's LLVM and every imported module) takes ~0.4 s, a third of a one-image cold
    start.  Everything written is flushed first; in-process callers (tests with a CliRunner,
    ``python -m``) or ``GCS_NO_FAST_EXIT=1`` get the normal return."""
    import contextlib
    import os
    import sys

    if Path(sys.argv[0]).name != "gcs" or os.environ.get("GCS_NO_FAST_EXIT"):
        return
    for stream in (console.file, err_console.file, sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)
