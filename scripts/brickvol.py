"""One bricked measurement in a process of its own (scripts/bench.py case bricks).

    python scripts/brickvol.py N DTYPE FOLDER BRICKS WORKERS WORKER_MEMORY [IMAGE.npy]

Renders bigvol.py's N^3 Marschner-Lobb volume (written by it first) with the same camera,
TF and 256^2 film as BRICKS^3 bricks on a local Dask cluster of WORKERS processes limited to
WORKER_MEMORY (e.g. 3GiB), through ``preint.distributed``; prints one JSON line: the frame's
seconds (cluster start excluded; the bricks' reads included), every worker's peak resident
memory (GiB, from the worker), the client's, the bricks rendered and skipped.
"""
import json
import os
import resource
import sys
import time

import numpy as np


def main():
    n, dtype, folder, count, workers, memory = sys.argv[1:7]
    n, count, workers = int(n), int(count), int(workers)
    path = os.path.join(folder, f"ml{n}_{dtype}.npy")
    tf = os.path.join(folder, "bigvol_tf.json")
    assert os.path.exists(path) and os.path.exists(tf), "run scripts/bigvol.py first"
    scene = os.path.join(folder, f"ml{n}_{dtype}.xml")
    with open(scene, "w") as f:
        f.write(f"""<scene version="3.0.0"><integrator type="preint"/>
<sensor type="perspective"><float name="fov" value="35"/>
<transform name="to_world"><lookat origin="1.8, -1.2, 1.6" target="0.5, 0.5, 0.5" up="0, 0, 1"/></transform>
<film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
<rfilter type="box"/></film></sensor>
<shape type="cube"><transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
<bsdf type="null"/><medium type="tfmedium" name="interior"><string name="filename" value="{path}"/>
<string name="transfer_function" value="{tf}"/></medium></shape></scene>""")
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401
    from preint import distributed
    from preint_cli import parse_size
    from dask.distributed import Client, LocalCluster
    gib = parse_size(memory)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, memory_limit=int(gib * 2**30),
                           host="127.0.0.1", dashboard_address=None, silence_logs=50)
    client = Client(cluster)
    try:
        run_bricks, run_ranges = distributed.runners(client)
        t = time.perf_counter()
        plan = distributed.Plan(("file", scene, {}), count, "llvm_ad_rgb", run_ranges, gib)
        stats = {}
        img = np.asarray(distributed.render(plan, run_bricks, stats=stats))
        seconds = time.perf_counter() - t
        peaks = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20)
    finally:
        client.close()
        cluster.close()
    if len(sys.argv) > 7:
        np.save(sys.argv[7], img)
    print(json.dumps({"n": n, "dtype": dtype, "bricks": count ** 3, "workers": workers, "worker_memory_gib": gib,
                      "file_gib": os.path.getsize(path) / 2**30, "frame_s": seconds,
                      "worker_peak_rss_gib": sorted(peaks.values()),
                      "client_peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
                      "rendered": stats["rendered"], "skipped": stats["skipped"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
