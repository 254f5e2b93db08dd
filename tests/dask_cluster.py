"""A Dask LocalCluster on loopback for the sweep tests, in a process of its own (Dask stays out
of the test process, whose warnings are errors): ``python -m tests.dask_cluster``.

It prints one JSON line, {"address", "workers": {worker address: pid}}, then answers lines on
stdin: ``processing`` prints {worker pid: tasks it is running or has queued}, ``quit`` closes
the cluster and exits. Two worker processes with one thread each, each behind a nanny that
restarts it if it dies; the scheduler listens on 127.0.0.1 only, and no dashboard.
"""

from __future__ import annotations

import json
import logging
import os
import sys


def main() -> None:
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        print(json.dumps({"address": cluster.scheduler_address,
                          "workers": client.run(os.getpid)}), flush=True)
        for line in sys.stdin:
            if line.strip() == "processing":
                pids = client.run(os.getpid)
                busy = {pids[w]: len(keys) for w, keys in client.processing().items()
                        if w in pids}
                print(json.dumps(busy), flush=True)
            elif line.strip() == "quit":
                break


if __name__ == "__main__":
    main()
