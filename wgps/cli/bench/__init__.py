"""Benchmarks: world steps and images, linearisation, training phases, sampling, torch threads.

    wgps bench world|dynamics|train|sampling|threads [options]

Each target has its own options (``wgps bench TARGET --help``); ``--json`` prints its figures as JSON.
"""

TARGETS = {
    "world": "wgps.cli.bench.world",
    "dynamics": "wgps.cli.bench.dynamics",
    "train": "wgps.cli.bench.train",
    "sampling": "wgps.cli.bench.sampling",
    "threads": "wgps.cli.bench.threads",
}
