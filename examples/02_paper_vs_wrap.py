"""Why satbake's default tables are integers: the paper's float32 tables against float64 truth.

Builds order 1-3 tables of one face of the bundled probe with a synthetic sun added, in the
paper's encoding (float32, mean offset) and in ``wrap`` (exact integers), and prints the maximum
relative error of a 5-texel filter against the float64 direct convolution.  Self-checking: wrap
must stay within its stated bound (step / 2).

Run: .venv/bin/python examples/02_paper_vs_wrap.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import satbake
from satbake.sat import tables as sat

HERE = Path(__file__).resolve().parent


def main() -> None:
    probe = satbake.load_probe(HERE / "probes" / "courtyard.exr")
    face = satbake.to_dual_paraboloid(probe, 96).front.copy()
    face[60:62, 60:62] = 1e5  # a sun: 1e5 against a mean of about 1
    width = 5
    print(f"face {face.shape[0]}^2, sun 1e5, width {width}: max relative error vs float64")
    print(f"{'order':>5} {'paper':>10} {'wrap':>10} {'wrap bound ok':>14}")
    for order in sat.ORDERS:
        ref = sat.direct_filter(face, order, width)
        ok = ~np.isnan(ref)
        row = []
        for encoding in ("paper", "wrap"):
            table = satbake.build_sat(face, order, backend="cpu", encoding=encoding, max_width=8)
            got = table.filter(width)
            row.append(float(np.max(np.abs(got[ok] - ref[ok]) / ref[ok])))
        wrap = satbake.build_sat(face, order, backend="cpu", encoding="wrap", max_width=8)
        within = bool(np.all(np.abs(wrap.filter(width) - ref)[ok] <= wrap.error_bound(width)[ok]))
        print(f"{order:>5} {row[0]:>10.2e} {row[1]:>10.2e} {within!s:>14}")
        assert within


if __name__ == "__main__":
    main()
