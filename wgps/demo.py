"""``python -m wgps.demo``: the same as ``wgps demo`` (:mod:`wgps.cli.demo`)."""

if __name__ == "__main__":
    from wgps.cli import alias

    alias("demo")
