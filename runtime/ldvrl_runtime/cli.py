"""`ldvrl-run`: the deployable runtime's command line (serving the exported DQN comes in a later issue)."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="ldvrl-run: the deployable tracker runtime (numpy + OpenCV + ONNX Runtime only).")


@app.command()
def info() -> None:
    """Print the runtime's version and the libraries it runs on."""
    import cv2
    import numpy as np
    import onnxruntime as ort

    import ldvrl_runtime

    typer.echo(f"ldvrl_runtime {ldvrl_runtime.__version__}")
    typer.echo(f"numpy {np.__version__}, opencv {cv2.__version__}, onnxruntime {ort.__version__}")


def main() -> None:
    app()
