"""Peak memory of a primal frame or a reverse-mode gradient, in a process of its own
(scripts/bench.py case gradients: peak RSS is per process).

    python scripts/gradmem.py primal|gradient MODE STEP TF.json RES

Loads the CT head (../shared/data/headsq.nrrd) with TF.json under ``preint`` (MODE, STEP
voxels), renders one frame (primal) or one gradient of an L2 loss with respect to tf_color
and tf_extinction (gradient) three times, and prints one JSON line: the RSS once the scene
is loaded and the peak RSS from then on (the kernel's high-water mark, reset after loading
through /proc/self/clear_refs), in GiB.
"""
import json
import os
import sys


def rss_gib():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 30


def hwm_gib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 2 ** 20
    return float("nan")


def main():
    what, mode, step, tf, res = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4], int(sys.argv[5])
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from benchmarks import common as bench
    import drjit as dr
    import mitsuba as mi
    sc = bench.head_scene(tf, bench.preint_int(mode, step), res)
    params = mi.traverse(sc)
    keys = [bench.KEY + "tf_color", bench.KEY + "tf_extinction"]
    if what == "gradient":
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
    loaded = rss_gib()
    with open("/proc/self/clear_refs", "w") as f:     # the peak from here on
        f.write("5")
    for _ in range(3):
        if what == "gradient":
            img = mi.render(sc, params, spp=1, seed=0)
            dr.backward(dr.mean(dr.square(img - 0.1), axis=None))
            dr.eval(*[dr.grad(params[k]) for k in keys])
        else:
            dr.eval(mi.render(sc, spp=1, seed=0))
        dr.sync_thread()
    peak = hwm_gib()
    print(json.dumps({"what": what, "mode": mode, "step": step, "loaded_gib": loaded, "peak_gib": peak}))


if __name__ == "__main__":
    main()
