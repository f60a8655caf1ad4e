"""Where the study's independent pieces of work run: in this process (the default), on a local
process pool (`--jobs N`), or on a Dask cluster (`--scheduler tcp://HOST:PORT`, `distributed`).

The pieces (a vision campaign, one optimizer seed's search and Monte Carlo batch) are pure
functions of their seeds, so every engine returns what the serial run does, bit for bit:
`runner` yields a `map(fn, items)` that keeps the items' order, and nothing else changes.
A cluster's workers need the same orthocal_ros, numpy and scipy as the client (the pieces are
pickled by reference to their module functions).
"""
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
import multiprocessing as mp

from ..errors import InvalidInputError

CONNECT_S = 15          # how long a --scheduler address may take to answer


def serial_map(fn, items):
    """The default engine: this process, in order."""
    return map(fn, items)


@contextmanager
def runner(jobs=1, scheduler=None):
    """A map(fn, items) -> iterator of results in the items' order, on `scheduler` (a Dask
    scheduler address) if given, else on `jobs` local processes (1: this process)."""
    if scheduler:
        try:
            from distributed import Client  # inner import: optional, heavy, only with a cluster
        except ImportError as err:
            raise InvalidInputError(f"--scheduler needs dask's distributed package: {err}")
        try:
            client = Client(scheduler, timeout=CONNECT_S)
        except (OSError, TimeoutError, ValueError) as err:    # refused, silent, or no address
            raise InvalidInputError(f"no Dask scheduler answers at {scheduler}: "
                                    f"{' '.join(str(err).split())}")

        def dask_map(fn, items):
            futures = client.map(fn, list(items), pure=False)
            return (f.result() for f in futures)
        try:
            yield dask_map
        finally:
            client.close()
        return
    jobs = int(jobs)
    if jobs < 1:
        raise InvalidInputError(f"--jobs must be at least 1, not {jobs}")
    if jobs == 1:
        yield serial_map
        return
    # forkserver: the workers start clean (no threads or open ROS contexts of the parent)
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("forkserver")) as ex:
        yield lambda fn, items: ex.map(fn, list(items))
