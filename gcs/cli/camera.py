"""``gcs camera``: ``list`` (V4L2 devices), ``test URL`` (format, frame rate, latency and a
detection overlay PNG of any camera source), ``calibrate`` (chessboard -> ROS camera_info YAML)."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli.common import console, err_console, print_json
from gcs.cli.tables import print_rich_table
from gcs.errors import UsageError

app = typer.Typer(no_args_is_help=True, help="Cameras: list devices, test a source, calibrate.")


@app.command("calibrate")
def calibrate(
    images: list[Path] = typer.Argument(..., help="Chessboard images (files or folders)."),
    board: str = typer.Option("9x6", "--board", help="Inner corners COLSxROWS, e.g. 9x6."),
    square: float = typer.Option(..., "--square", help="Side of one chessboard square [m]."),
    out: Path = typer.Option(..., "--out", "-o", help="Output ROS camera_info YAML."),
    name: str = typer.Option(None, "--name", help="camera_name in the YAML (default: file stem)."),
    k3: bool = typer.Option(False, "--k3", help="Also estimate k3 (default: k3 fixed at 0)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as one JSON object."),
) -> None:
    """Calibrate a camera from chessboard images and write ROS camera_info YAML.

    Prints the reprojection error (RMS over all corners, and per image) and names the images in
    which the board was not found.
    """
    from gcs.vision.calibration import calibrate_images, parse_board

    cols_rows = parse_board(board)
    if not square > 0:
        raise UsageError(f"--square: must be > 0 m, got {square}")
    res = calibrate_images(images, cols_rows, square, name or out.stem, fix_k3=not k3)
    try:
        out.write_text(res.camera.to_ros_yaml())
    except OSError as e:
        raise UsageError(f"{out}: cannot write: {e.strerror}") from None
    cam = res.camera
    if json_out:
        print_json(
            {
                "out": str(out),
                "rms_px": res.rms_px,
                "image_size": [cam.width, cam.height],
                "camera_matrix": cam.K.tolist(),
                "distortion_coefficients": cam.dist.tolist(),
                "per_view_rms_px": res.per_view_rms_px,
                "rejected": res.rejected,
            }
        )
        return
    from rich.table import Table

    for f in res.rejected:
        err_console.print(f"[yellow]warning:[/] {f}: board {board} not found, image skipped")
    t = Table(title=f"{len(res.per_view_rms_px)} views, board {board}, square {square} m")
    t.add_column("image")
    t.add_column("RMS [px]", justify="right")
    for f, e in res.per_view_rms_px.items():
        t.add_row(f, f"{e:.3f}")
    print_rich_table(t)
    console.print(
        f"reprojection error: [bold]{res.rms_px:.3f} px[/] RMS   "
        f"fx={cam.fx:.2f} fy={cam.fy:.2f} cx={cam.K[0, 2]:.2f} cy={cam.K[1, 2]:.2f}   "
        f"dist={[round(float(d), 5) for d in cam.dist]}"
    )
    console.print(f"wrote {out}")


@app.command("list")
def list_cameras(
    json_out: bool = typer.Option(False, "--json", help="Print a JSON list of devices."),
) -> None:
    """List the V4L2 video devices (/dev/video*) with their driver's names and URLs."""
    from gcs.onboard.v4l2 import list_devices

    devs = list_devices()
    if json_out:
        print_json(devs)
        return
    if not devs:
        console.print("no V4L2 video devices (/dev/video*)")
        return
    for d in devs:
        console.print(f"{d['url']:24s} {d['name']}", highlight=False)


@app.command("test")
def test_camera(
    url: str = typer.Argument(
        ...,
        help="Camera URL (v4l2:/dev/video0?width=640&height=480&fps=30&format=GREY, a "
        "video file, an image folder, sim://HOST:PORT).",
    ),
    frames: int = typer.Option(90, "--frames", help="Frames to read."),
    calibration: Path | None = typer.Option(
        None,
        "--camera",
        help="Camera calibration (ROS camera_info YAML) for the detector "
        "(default: an ideal 70-degree lens of the frame's size).",
    ),
    outer_diameter: float = typer.Option(0.18, "--outer-diameter", help="Pattern d_o [m]."),
    overlay: Path = typer.Option(
        Path("camera-test.png"), "--overlay", help="Write the last frame with its detections."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the report as one JSON object."),
) -> None:
    """Open a camera, read FRAMES frames and report its format, frame rate and latency; run
    the ring detector on them and write the last frame with its detections to a PNG."""
    from gcs.cli.detect import write_detection_overlay
    from gcs.onboard.camera_test import camera_test

    if not url.strip():
        raise UsageError("URL: empty (a v4l2: URL, a video file, an image folder or sim://)")
    if frames < 1:
        raise UsageError(f"--frames: must be >= 1, got {frames}")
    if not outer_diameter > 0:
        raise UsageError(f"--outer-diameter: must be > 0 m, got {outer_diameter}")
    res = camera_test(url, frames, calibration, outer_diameter)
    write_detection_overlay(res.last_gray, res.detections, res.camera, res.geometry, overlay)
    rep = {**res.report, "overlay": str(overlay)}
    if json_out:
        print_json(rep)
        return
    lat = rep["latency_ms_median"]
    console.print(
        f"{rep['url']}: {rep['width']}x{rep['height']} {rep['format'] or '?'}, "
        f"{rep['frames']} frames ({rep['dropped']} dropped), {rep['fps']:.1f} fps measured"
        + (f", latency {lat:.1f} ms median ({rep['timestamps']} timestamps)" if lat is not None
           else "")
        + (f", exposure {1e3 * rep['exposure_s']:.2f} ms" if rep["exposure_s"] else ""),
        highlight=False, soft_wrap=True,
    )  # fmt: skip
    console.print(
        f"detections in {rep['frames_with_detections']}/{rep['frames']} frames, "
        f"{rep['detect_ms_median']:.2f} ms median; overlay {rep['overlay']}",
        highlight=False, soft_wrap=True,
    )  # fmt: skip
