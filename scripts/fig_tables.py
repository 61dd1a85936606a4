"""Figure 5: memory and build time of every table kind, N = 256, 1024, 4096 (12 bit).

Full 2-D (self-attenuation), 2-D without self-attenuation, 1-D integral functions and
the 1-D arithmetic-mean table; and what the project does when a table would not fit its
memory budget (the integrator's own error message).  Writes results/fig_tables/.
"""
import statistics
import sys
import time

import figlib as F
from preint import tables
from preint.tf import TransferFunction

KINDS = {"full 2-D": lambda tf, n, d: tables.full2d_table(tf, n, d),
         "2-D, no self-attenuation": lambda tf, n, d: tables.nosa2d_table(tf, n, d),
         "1-D integral functions": lambda tf, n, d: tables.nosa_table(tf, n),
         "1-D arithmetic mean": lambda tf, n, d: tables.mean1d_table(tf, n, d)}


def main():
    out = F.out_dir("tables")
    tf = TransferFunction(**F.SMOOTH)
    d = 1 / 256
    rows = []
    for n in (256, 1024, 4096):
        for kind, build in KINDS.items():
            build(tf, n, d)  # warm-up: Dr.Jit traces the 2-D builder once per N
            times = []
            for _ in range(2 if n == 4096 and "2-D" in kind else 5):
                t = time.perf_counter()
                build(tf, n, d)
                times.append(time.perf_counter() - t)
            nbytes = tables.table_bytes("full2d" if "2-D" in kind else "tf", n)
            rows.append({"kind": kind, "N": n, "build_ms": 1e3 * statistics.median(times), "MiB": nbytes / 2**20})
    # what happens when the full table does not fit: the integrator refuses before any work
    try:
        F.mi.load_dict({"type": "preint", "classification": "preint", "table_size": 4096, "max_table_mib": 64})
        refusal = None
    except Exception as e:
        refusal = F.preint.PreintError.MARK + str(e).split(F.preint.PreintError.MARK)[-1].splitlines()[0] \
            if F.preint.PreintError.MARK in str(e) else str(e).splitlines()[0]
    fig, ax = F.plt.subplots(1, 2, figsize=(11, 4))
    for kind in KINDS:
        sel = [r for r in rows if r["kind"] == kind]
        ax[0].loglog([r["N"] for r in sel], [r["build_ms"] for r in sel], "o-", label=kind)
        ax[1].loglog([r["N"] for r in sel], [r["MiB"] for r in sel], "o-", label=kind)
    ax[0].set_xlabel("N (entries per TF axis)"), ax[0].set_ylabel("build time [ms]")
    ax[1].set_xlabel("N"), ax[1].set_ylabel("memory, float32 RGBA [MiB]")
    ax[0].legend(fontsize=8)
    ax[1].axhline(256, color="grey", lw=0.8)
    ax[1].text(300, 300, "default budget max_table_mib = 256", fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{out}/figure.png", dpi=110)
    F.save_json({"rows": rows, "refusal_over_budget": refusal}, f"{out}/numbers.json")
    F.log(f"[fig_tables] {rows}\n[fig_tables] refusal: {refusal}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
