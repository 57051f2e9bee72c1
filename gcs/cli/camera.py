"""``gcs camera calibrate``: chessboard calibration -> ROS camera_info YAML (issue 3, item 5)."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli.common import console, err_console, print_json
from gcs.cli.tables import print_rich_table
from gcs.errors import UsageError

app = typer.Typer(no_args_is_help=True, help="Camera calibration.")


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
