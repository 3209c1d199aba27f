import argparse
import sys

from tools.eval.cli import add_arguments, run

p = argparse.ArgumentParser(prog="python -m tools.eval")
add_arguments(p)
sys.exit(run(p.parse_args()))
