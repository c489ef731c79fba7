"""The worker process of :mod:`mbesreg.pair_worker`: ``python -m mbesreg._worker FD``.

It talks to its parent over a socket (file descriptor ``FD``, a
``multiprocessing.connection.Connection``): first a setup message (the adapter's
``module:function``, how it gets a model (``"checkpoint"``: a built-in learned method's
``load_model(model_path, params, device)``; ``"params"``: an external adapter's
``load_model(params, device)``; ``None``: no model), params, threads, model path, device),
answered ``("ready", None)`` or
``("fatal", message)``; then one task per pair (source, reference, ground truth or None,
seed, pair id, stored results or None, descriptor seed or None:
:class:`~mbesreg.methods.base.MethodContext`), answered ``("ok", (result, runtime_s))`` or
``("error", (message, tb))``. The result is the function's return value: a
``MethodResult`` of ``register`` (its correspondences derived from its features, see
:meth:`~mbesreg.methods.base.MethodResult.with_correspondences`), or the dict of arrays of
an adapter's ``describe``.
A separate interpreter (not ``multiprocessing``'s spawn) so that it never re-imports the
caller's ``__main__`` (a Snakemake script) and its thread settings apply before Open3D or
torch are imported.
"""

from __future__ import annotations

import sys
import time
import traceback
from multiprocessing.connection import Connection


def serve(conn: Connection) -> None:
    from .methods import load_adapter
    from .methods.base import MethodContext, MethodResult

    target, model_from, params, threads, model_path, device = conn.recv()
    try:
        mod = load_adapter(target)
        model = None
        if model_from == "checkpoint":
            import torch

            torch.set_num_threads(threads)
            model = mod.load_model(model_path, params, device)
        elif model_from == "params":
            model = mod.load_model(params, device)
        conn.send(("ready", None))
    except Exception as e:  # report the load failure once, then stop
        conn.send(("fatal", f"{type(e).__name__}: {e}"))
        return
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        src, ref, T_gt, seed, pair_id, stored, descriptor_seed = task
        ctx = MethodContext(T_ref_src_gt=T_gt, model=model, seed=seed, pair_id=pair_id,
                            stored=stored, descriptor_seed=descriptor_seed)  # fmt: skip
        try:
            t0 = time.perf_counter()
            res = mod.register(src, ref, params, threads=threads, context=ctx)
            dt = time.perf_counter() - t0
            if isinstance(res, MethodResult):  # scoring only (IR/FMR): outside the timing
                res = res.with_correspondences()
            conn.send(("ok", (res, dt)))
        except Exception as e:
            conn.send(("error", (f"{type(e).__name__}: {e}", traceback.format_exc(limit=3))))


if __name__ == "__main__":
    serve(Connection(int(sys.argv[1])))
