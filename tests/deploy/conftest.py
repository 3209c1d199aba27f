import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MAKE_CERTS = ROOT / "deploy" / "zenoh" / "make-certs.sh"


@pytest.fixture(scope="session")
def workdir(tmp_path_factory) -> Path:
    """A directory holding ./certs from deploy/zenoh/make-certs.sh, as the TLS profiles expect."""
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl CLI to make certificates")
    work = tmp_path_factory.mktemp("tls")
    out = subprocess.run(["bash", str(MAKE_CERTS), str(work / "certs")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for name in ("ca", "router", "client", "controller"):
        assert (work / "certs" / f"{name}.pem").is_file() and (work / "certs" / f"{name}-key.pem").is_file()
    return work
