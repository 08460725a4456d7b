"""A local stand-in for ``python:3.11-slim`` where no image registry can be reached.

The deployment test builds the project's unmodified Dockerfile, whose ``FROM`` names
``python:3.11-slim``. Without a registry that image is made here, from the machine's own
Debian mirror: ``debootstrap --variant=minbase bookworm``, Debian's ``python3``, ``python3-pip``
and ``python3-venv`` installed by ``chroot``, the ``EXTERNALLY-MANAGED`` marker removed,
``python``/``pip`` linked in ``/usr/local/bin`` (where the official image has them), the
machine's CA bundle copied in with a ``/etc/pip.conf`` naming it and carrying the machine's
package-index settings, so ``pip install`` inside the build reaches the index the way pip on
this machine does. The folder becomes the image by ``tar -C DIR -c . | docker import``.

Nothing about the machine is written into the repository: the mirror and the pip settings
are read at run time. The root file system is kept as a tarball under
``/var/cache/semidae-deploy`` (and the imported image stays in the engine), so a machine
that keeps either makes the base once.

Run by hand: ``python -m tests.support.stand_in`` (root, a running Docker engine).
"""
from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BASE_IMAGE = "python:3.11-slim"
SUITE = "bookworm"
CACHE_DIR = Path(os.environ.get("SEMIDAE_DEPLOY_CACHE", "/var/cache/semidae-deploy"))
#: pip settings carried into the image: where the index is and how patient to be with it
PIP_KEYS = ("index-url", "extra-index-url", "trusted-host", "timeout", "default-timeout", "retries", "proxy")
#: where the machine's CA bundle goes inside the image (named by its /etc/pip.conf)
IMAGE_CA = "/etc/ssl/certs/semidae-host-ca.crt"
#: what the official image sets beside its files
IMAGE_CHANGES = ("ENV LANG=C.UTF-8", "ENV PATH=/usr/local/bin:/usr/local/sbin:/usr/sbin:/usr/bin:/sbin:/bin",
                 'CMD ["python3"]')


def _one_line_sources(text: str) -> list[tuple[str, list[str]]]:
    """``deb [opts] URI SUITE COMPONENTS...`` lines -> [(uri, [suite])]."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line.startswith("deb "):
            continue
        line = re.sub(r"\[[^\]]*\]", " ", line[4:])
        parts = line.split()
        if len(parts) >= 2:
            out.append((parts[0], [parts[1]]))
    return out


def _deb822_sources(text: str) -> list[tuple[str, list[str]]]:
    """deb822 stanzas (``Types: deb``, ``URIs:``, ``Suites:``) -> [(uri, suites)], disabled ones skipped."""
    out = []
    for stanza in re.split(r"\n\s*\n", text):
        fields: dict[str, str] = {}
        for line in stanza.splitlines():
            if line.lstrip().startswith("#") or ":" not in line or line[:1].isspace():
                continue
            key, _, value = line.partition(":")
            fields[key.strip().lower()] = value.strip()
        if "deb" not in fields.get("types", "").split() or fields.get("enabled", "yes").lower() == "no":
            continue
        suites = fields.get("suites", "").split()
        out.extend((uri, suites) for uri in fields.get("uris", "").split())
    return out


def apt_mirror(root: str = "/", suite: str = SUITE) -> str:
    """The Debian mirror this machine's apt uses for ``suite`` (read from its apt sources).

    One-line files (``sources.list``, ``*.list``) and deb822 files (``*.sources``) are read;
    files renamed away (``*.disabled``) are not. RuntimeError when no source names the suite.
    """
    sources: list[tuple[str, list[str]]] = []
    main = Path(root, "etc/apt/sources.list")
    if main.is_file():
        sources += _one_line_sources(main.read_text(errors="replace"))
    for path in sorted(glob.glob(os.path.join(root, "etc/apt/sources.list.d/*"))):
        text = Path(path).read_text(errors="replace")
        if path.endswith(".list"):
            sources += _one_line_sources(text)
        elif path.endswith(".sources"):
            sources += _deb822_sources(text)
    for uri, suites in sources:
        if suite in suites and uri.startswith(("http://", "https://")):
            return uri
    raise RuntimeError(f"no apt source of this machine names the suite {suite!r} "
                       "(looked in /etc/apt/sources.list and /etc/apt/sources.list.d)")


def pip_settings(python: str = sys.executable) -> dict[str, str]:
    """This machine's pip index settings (``pip config list``: files and ``PIP_*`` variables).

    Only what a build container can use: index URLs over http(s) (local ``file://`` indexes and
    ``find-links`` folders are not in the image), trusted hosts, timeouts, retries, a proxy.
    """
    run = subprocess.run([python, "-m", "pip", "config", "list"], capture_output=True, text=True)
    found: dict[str, str] = {}
    for line in run.stdout.splitlines():
        m = re.fullmatch(r"[^.]*\.([a-z-]+)='(.*)'", line.strip())
        if m and m.group(1) in PIP_KEYS:
            found[m.group(1)] = m.group(2)   # later lines (environment) win, as in pip
    for key in ("index-url", "extra-index-url"):
        if key in found:
            urls = [u for u in found[key].split() if u.startswith(("http://", "https://"))]
            if urls:
                found[key] = " ".join(urls)
            else:
                del found[key]
    return found


def ca_bundle() -> Path:
    """The CA bundle this machine trusts (pip's ``cert``, then SSL_CERT_FILE, then OpenSSL's default)."""
    run = subprocess.run([sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True)
    candidates = [m.group(1) for m in re.finditer(r"\.cert='(.*)'", run.stdout)][::-1]
    candidates += [os.environ.get("SSL_CERT_FILE", ""), os.environ.get("REQUESTS_CA_BUNDLE", "")]
    import ssl

    candidates += [ssl.get_default_verify_paths().cafile or "", "/etc/ssl/certs/ca-certificates.crt"]
    for c in candidates:
        if c and Path(c).is_file():
            return Path(c)
    raise RuntimeError("no CA bundle found on this machine (pip cert, SSL_CERT_FILE, OpenSSL default)")


def pip_conf(settings: dict[str, str], cert: str = IMAGE_CA) -> str:
    """The ``/etc/pip.conf`` of the stand-in: the CA bundle plus the carried index settings."""
    lines = ["[global]", f"cert = {cert}"]
    lines += [f"{k} = {v}" for k, v in sorted(settings.items())]
    return "\n".join(lines) + "\n"


def _run(cmd: list[str], **kw) -> None:
    subprocess.run(cmd, check=True, **kw)


def make_rootfs(target: Path, mirror: str) -> None:
    """Debootstrap ``target`` and make it look like ``python:3.11-slim`` to a Dockerfile."""
    _run(["debootstrap", "--variant=minbase", SUITE, str(target), mirror], stdout=subprocess.DEVNULL)
    shutil.copy2("/etc/resolv.conf", target / "etc/resolv.conf")
    env = {"PATH": "/usr/sbin:/usr/bin:/sbin:/bin", "DEBIAN_FRONTEND": "noninteractive", "LC_ALL": "C"}
    _run(["chroot", str(target), "apt-get", "install", "-y", "-q", "--no-install-recommends",
          "python3", "python3-pip", "python3-venv"], env=env, stdout=subprocess.DEVNULL)
    _run(["chroot", str(target), "apt-get", "clean"], env=env)
    for marker in target.glob("usr/lib/python3*/EXTERNALLY-MANAGED"):
        marker.unlink()
    local_bin = target / "usr/local/bin"
    local_bin.mkdir(parents=True, exist_ok=True)
    for name, dest in (("python", "/usr/bin/python3"), ("python3", "/usr/bin/python3"), ("pip", "/usr/bin/pip3"),
                       ("pip3", "/usr/bin/pip3")):
        link = local_bin / name
        if not link.exists():
            link.symlink_to(dest)
    shutil.copy2(ca_bundle(), target / IMAGE_CA.lstrip("/"))
    (target / "etc/pip.conf").write_text(pip_conf(pip_settings()))
    (target / "etc/resolv.conf").unlink()  # the engine provides its own
    shutil.rmtree(target / "var/lib/apt/lists", ignore_errors=True)
    (target / "var/lib/apt/lists/partial").mkdir(parents=True)


def _changes() -> list[str]:
    return [arg for change in IMAGE_CHANGES for arg in ("--change", change)]


def image_exists(tag: str = BASE_IMAGE) -> bool:
    return subprocess.run(["docker", "image", "inspect", tag], capture_output=True).returncode == 0


def cached_tarball() -> Path:
    """Where the stand-in's root file system is kept between runs."""
    return CACHE_DIR / f"{SUITE}-python3-rootfs.tar"


def ensure_base_image(tag: str = BASE_IMAGE, log=print) -> str:
    """Make ``tag`` in the engine if it is missing: from the cached tarball, else from scratch.

    Returns how it was obtained: ``"present"``, ``"cached tarball"`` or ``"debootstrap"``.
    """
    if image_exists(tag):
        return "present"
    tarball = cached_tarball()
    if tarball.is_file():
        with tarball.open("rb") as fh:
            _run(["docker", "import", *_changes(), "-", tag], stdin=fh, stdout=subprocess.DEVNULL)
        return "cached tarball"
    mirror = apt_mirror()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="semidae-rootfs-") as tmp:
        target = Path(tmp) / "root"
        make_rootfs(target, mirror)
        try:
            CACHE_DIR.mkdir(parents=True, exist_ok=True)
            # a name of its own, renamed into place: two runs at once never see half a tarball
            fd, partial = tempfile.mkstemp(dir=CACHE_DIR, suffix=".tar.partial")
            with os.fdopen(fd, "wb") as fh:
                _run(["tar", "--numeric-owner", "-C", str(target), "-c", "."], stdout=fh)
            os.replace(partial, tarball)
            source = tarball
        except OSError:  # no writable cache: import straight from the folder
            source = None
        if source is not None:
            with source.open("rb") as fh:
                _run(["docker", "import", *_changes(), "-", tag], stdin=fh, stdout=subprocess.DEVNULL)
        else:
            tar = subprocess.Popen(["tar", "--numeric-owner", "-C", str(target), "-c", "."], stdout=subprocess.PIPE)
            _run(["docker", "import", *_changes(), "-", tag], stdin=tar.stdout, stdout=subprocess.DEVNULL)
            tar.wait()
    log(f"stand-in {tag} made by debootstrap from the machine's mirror in {time.monotonic() - t0:.0f} s")
    return "debootstrap"


if __name__ == "__main__":
    print(ensure_base_image())
