"""`cellbot bench`: run the benchmark suite (cellbot.bench) and print a table, or JSON for machines."""

from __future__ import annotations

import json

from .settings_file import option


def register(sub) -> None:
    bench = sub.add_parser(
        "bench", help="measure how fast the system is: every figure with its target, nothing asserted"
    )
    bench.add_argument(
        "--quick",
        action="store_true",
        help="fewer repetitions, slow alternatives skipped (under a minute; CI's smoke run)",
    )
    bench.add_argument("--json", action="store_true", help="print the report as JSON instead of tables")
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks of the suite")
    bench.add_argument("--list", action="store_true", help="list the suite's benchmarks and exit")
    bench.add_argument(
        "--blas-threads",
        type=option(int, minimum=1),
        metavar="N",
        help="limit BLAS/OpenMP threads in this process (default: the libraries' own); 1 steadies a busy machine",
    )
    bench.set_defaults(func=_bench)


def _bench(args) -> int:
    from rich.console import Console
    from threadpoolctl import threadpool_limits

    from . import bench
    from .errors import UserError

    if args.list:
        for item in bench.SUITE:
            print(f"{item.name:20} {item.function:55} {item.title}")
        return 0
    try:
        chosen = bench.select(args.only)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    progress = Console(stderr=True)
    outcomes = []
    with threadpool_limits(args.blas_threads):  # None: no limit
        machine_info, versions = bench.machine(), bench.versions()
        for item in chosen:
            with progress.status(f"{item.name}: {item.title}"):
                outcome = bench.run(item, args.quick)
            progress.print(
                f"{item.name}: {outcome.status} in {outcome.wall_s:.1f} s"
                + (f" ({outcome.reason})" if outcome.reason else "")
            )
            outcomes.append(outcome)
    doc = bench.report(outcomes, args.quick, machine_info, versions)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        bench.print_report(doc, Console(width=160))
    return 0
