"""predict_action latency: reference recipe vs optimised path, measured in the same run.

Same options as `gelfusion bench` (see --help). Example, the numbers of the report:
    python benchmarks/inference.py --sizes small paper --threads 2
"""

import argparse
import sys

from gelfusion.commands import bench

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench.add_arguments(parser)
    sys.exit(bench.run(parser.parse_args()))
