import pytest

from tools.train.synthetic import write_square_demos


@pytest.fixture(scope="session")
def square_demos(tmp_path_factory):
    """Six real mp4 demos (64 px, 30 frames) of a coloured square carried to a goal mark."""
    out = tmp_path_factory.mktemp("square_demos")
    return write_square_demos(out, count=6, frames=30, size=64, seed=0)
