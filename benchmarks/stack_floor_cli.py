"""The least a command line built on ccmma's stack costs: the floor under `ccmma calibrate`.

    python benchmarks/stack_floor_cli.py run SESSION.h5 OUT.yaml --seed 0

It uses each dependency the way the brief prescribes for ccmma, and does none of ccmma's work:
typer parses two arguments and an option; h5py reads the session's readings; one small
`@njit(cache=True, parallel=True)` kernel is called (with a warm cache this is numba's
per-process cost: its target context and typing registries, which import scipy.linalg for BLAS
whether the kernel needs it or not, and the start of the thread pool); scipy.optimize is imported,
as the Levenberg-Marquardt polish of the brief needs it (the baseline's `import scipy` is lazy and
loads nothing); rich prints a one-row table and pyyaml writes a two-key file. It sets up the
garbage collector as ccmma's console script does (ccmma_cli.cli.main: a young-generation
threshold of 50,000, and a freeze before exiting so that the interpreter's last collections skip
the dependencies' objects), so that the two differ only in the work ccmma does. Run by
end_to_end.py; ccmma's warm `calibrate` is compared with it as well as with the bare imports, to
separate what the stack costs from what ccmma adds.
"""

from __future__ import annotations

import gc

# before the imports: ccmma sets it before numba, scipy and h5py load (typer, rich and numpy come
# first there), so setting it earlier here can only make the floor cheaper, never ccmma look better
gc.set_threshold(50_000, *gc.get_threshold()[1:])

from pathlib import Path  # noqa: E402
from typing import Annotated  # noqa: E402

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import typer  # noqa: E402
import yaml  # noqa: E402
from numba import njit, prange  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402, F401  (the polish's dependency, as ccmma's)

app = typer.Typer(add_completion=False)


@njit(cache=True, parallel=True)
def _squares(x, out):
    for i in prange(x.shape[0]):
        out[i] = x[i] * x[i]


@app.command()
def run(session: Annotated[Path, typer.Argument()], output: Annotated[Path, typer.Argument()],
        seed: Annotated[int, typer.Option()] = 0):
    with h5py.File(session, "r") as f:
        angles = np.ascontiguousarray(f["readings"][...], dtype=np.float64).ravel()
    squares = np.empty_like(angles)
    _squares(angles, squares)
    s = float(squares.sum())
    t = Table()
    t.add_column("samples")
    t.add_column("sum of squares")
    t.add_row(str(angles.size), f"{s:.6g}")
    Console().print(t)
    output.write_text(yaml.safe_dump({"seed": seed, "sum_of_squares": float(s)}))


@app.command()
def other():
    """A second command, so that typer builds a group as ccmma's does."""


if __name__ == "__main__":
    try:
        app()
    finally:
        gc.freeze()
