"""The Dask side of the command line: its flags, checked before anything is loaded, the
client of a local or a running cluster, and the library's argument names as flags."""
import contextlib
import re
import sys

from .errors import UsageError


def cluster_flags(p):
    """The flags of a render spread over Dask workers or cut into bricks."""
    p.add_argument("--workers", type=int, help="a local Dask cluster of K processes: animate spreads frames "
                   "over it, --bricks a frame's bricks")
    p.add_argument("--scheduler", help="address of a running Dask scheduler to use instead")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="seconds for --scheduler to answer (default 30)")
    p.add_argument("--bricks", type=int, metavar="N", help="cut the volume into N^3 bricks, each read and "
                   "rendered by a worker (or here, one after another), composited per sample")
    p.add_argument("--worker-memory", metavar="SIZE", help="with --bricks: memory a worker may use (e.g. 3GiB); "
                   "a local cluster's workers are limited to it")


MAX_BRICKS = 16                # an axis: 4096 bricks in all


def check_cluster(args):
    """--workers, --scheduler, --connect-timeout, --bricks, --worker-memory: checked before
    anything is loaded (--bricks against the volume's voxels once its header is read)."""
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise UsageError(f"--workers: must lie in [1, 256], got {args.workers}")
    if args.scheduler is not None and not args.scheduler.strip():
        raise UsageError("--scheduler: empty address (give e.g. tcp://host:8786, or --workers K)")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers and --scheduler: give one (a local cluster, or a running one)")
    if not 0 < args.connect_timeout <= 300:
        raise UsageError(f"--connect-timeout: must lie in (0, 300] seconds, got {args.connect_timeout:g}")
    if args.bricks is not None and not 1 <= args.bricks <= MAX_BRICKS:
        raise UsageError(f"--bricks: bricks an axis must lie in [1, {MAX_BRICKS}], got {args.bricks}")
    args.worker_gib = None
    if args.worker_memory is not None:
        if args.bricks is None:
            raise UsageError("--worker-memory: only with --bricks (what one worker may hold)")
        args.worker_gib = parse_size(args.worker_memory)


SIZE_UNITS = {"": 2**30, "b": 1, "k": 2**10, "kb": 1e3, "kib": 2**10, "m": 2**20, "mb": 1e6, "mib": 2**20,
              "g": 2**30, "gb": 1e9, "gib": 2**30, "t": 2**40, "tb": 1e12, "tib": 2**40}


def parse_size(text):
    """GiB of a memory size such as 3GiB, 512MiB, 2.5G, 4e9B (a bare number: GiB)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", text)
    unit = m.group(2).lower() if m else None
    if m is None or unit not in SIZE_UNITS:
        raise UsageError(f"--worker-memory: cannot read '{text}' as a memory size (e.g. 3GiB, 512MiB, 2.5G)")
    gib = float(m.group(1)) * SIZE_UNITS[unit] / 2**30
    if not 0 < gib < 2**20:
        raise UsageError(f"--worker-memory: must be > 0 and < 1 PiB, got '{text}'")
    return gib


@contextlib.contextmanager
def dask_client(args, memory_gib=None):
    """A Dask client of --scheduler's cluster, of a local one of --workers processes (each
    limited to ``memory_gib`` when given), or None when neither is given."""
    if not (args.workers or args.scheduler):
        yield None
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--workers / --scheduler: needs dask.distributed (pip install -e '.[distributed]')")
    import warnings
    # a frame's tasks carry its samples' T_in (MBs): Dask's "Sending large graph" is noise here
    warnings.filterwarnings("ignore", message=".*Sending large graph.*")
    # the local scheduler's HTTP server (no dashboard) moves off a taken port 8787 with a warning
    warnings.filterwarnings("ignore", message="Port .* is already in use")
    # an interrupt exits at once (run_interruptible): multiprocessing's resource tracker, a
    # process of its own started with these -W options, would then list the workers'
    # semaphores, which the OS reclaims
    if "ignore:resource_tracker:UserWarning" not in sys.warnoptions:
        sys.warnoptions.append("ignore:resource_tracker:UserWarning")
    cluster = client = None
    try:
        if args.scheduler:
            client = connect(Client, args.scheduler, args.connect_timeout)
        else:
            limit = "auto" if memory_gib is None else int(memory_gib * 2**30)
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, memory_limit=limit,
                                   host="127.0.0.1", dashboard_address=None, silence_logs=50)
            client = Client(cluster)
        yield client
    finally:                         # closed on an error or an interrupt too (no leaked workers)
        for c in (client, cluster):
            if c is not None:
                try:
                    c.close()
                except Exception:   # noqa: BLE001  (closing after a failure: the failure is the message)
                    pass


def connect(Client, address, timeout):
    """A Dask client of the scheduler at ``address``, or one line within ``timeout`` seconds:
    Client's own timeout covers the TCP connect, not a server that accepts and never
    speaks, nor one that sends a frame length it never fills (a garbage length is a
    MemoryError), so the handshake runs in a thread that is waited for, then abandoned."""
    import threading
    box = {}

    def handshake():
        try:
            box["client"] = Client(address, timeout=timeout)
        except BaseException as e:          # anything the far end makes Dask raise
            box["error"] = e
    t = threading.Thread(target=handshake, daemon=True)
    t.start()
    t.join(timeout)
    if "client" in box:
        return box["client"]
    if t.is_alive():
        raise UsageError(f"--scheduler: {address} did not answer as a Dask scheduler within {timeout:g} s")
    e = box["error"]
    if isinstance(e, (OSError, TimeoutError)):
        raise UsageError(f"--scheduler: cannot reach {address} ({type(e).__name__})")
    raise UsageError(f"--scheduler: {address} is not a Dask scheduler (it answered {type(e).__name__})")


#: The library's argument names (``preint.distributed``'s messages begin with them) as the flags
FLAGS = {"bricks": "--bricks", "worker_memory": "--worker-memory", "spp": "--spp"}


@contextlib.contextmanager
def as_flags():
    """A library error that names one of its arguments, re-raised naming the flag instead."""
    from preint import PreintError
    try:
        yield
    except PreintError as e:
        name, sep, rest = str(e).partition(":")
        if sep and name in FLAGS:
            raise UsageError(FLAGS[name] + sep + rest) from e
        raise


def brick_plan(args, source, client, header):
    """(plan, run_bricks) of a --bricks render on ``client`` (None: in this process);
    ``header``: load_scene's scene (its tfmedium read one voxel)."""
    from preint import distributed
    run_bricks, run_ranges = distributed.runners(client)
    with as_flags():
        plan = distributed.Plan(source, args.bricks, args.variant, run_ranges, args.worker_gib, header)
    return plan, run_bricks


def render_bricks(plan, run_bricks, spp, seed=0, change=None, report=False):
    """A frame of ``plan`` (``preint.distributed.render``), its errors naming flags; with
    ``report``, a progress bar over its waves and a line of what the bricks did."""
    from preint import distributed
    from .output import ProgressBar
    stats, bar = {}, ProgressBar(None) if report else None
    with as_flags():
        img = distributed.render(plan, run_bricks, spp=spp or 0, seed=seed, change=change, stats=stats,
                                 progress=bar.update if bar else None)
    if report:
        bar.close()
        print(f"preint: {brick_report(plan, stats)}", file=sys.stderr)
    return img


def brick_report(plan, stats):
    """One line: the bricks rendered and skipped, the waves, the slowest task and the largest
    worker peak."""
    skipped = stats.get("skipped", {})
    tasks = stats.get("bricks", [])
    line = (f"bricks: {stats.get('rendered', 0)} of {len(plan.specs)} rendered ({skipped.get('empty', 0)} empty for "
            f"the TF, {skipped.get('occluded', 0)} behind opaque ones, {skipped.get('missed', 0)} outside the view) "
            f"in {len(set(stats.get('waves', {}).values()))} waves")
    if tasks:
        line += (f"; slowest brick {max(t['seconds'] for t in tasks):.2f} s, largest worker peak "
                 f"{max(t['peak_gib'] for t in tasks):.2f} GiB")
    return line
