"""Is a folder on a network filesystem? From the mount table (``/proc/self/mountinfo``).

SQLite's write-ahead log keeps its index in shared memory (``-shm``) and relies on POSIX
locks; both work only when every process using the database runs on one host with a local
disk (SQLite's documentation, "WAL mode ... does not work over a network filesystem"). The
store therefore refuses a data directory whose mount is NFS, SMB/CIFS, FUSE (sshfs, s3fs,
gcsfuse ...) or a cluster filesystem.

mountinfo line format (proc(5))::

    36 35 98:0 /mnt1 /mnt/parent rw,noatime master:1 - ext3 /dev/root rw,errors=continue
    (1)(2)(3)   (4)   (5)         (6)        (7)     (8) (9)  (10)      (11)

field 5 is the mount point (octal escapes such as ``\\040`` for a space), field 9 after the
``-`` separator the filesystem type.
"""
from __future__ import annotations

import os
from pathlib import Path

MOUNTINFO = "/proc/self/mountinfo"

#: Filesystem types on which SQLite WAL is unsafe. ``fuse`` and ``fuse.*`` cover every FUSE
#: filesystem (most are network-backed; a local one is rare for a service's data).
NETWORK_TYPES = frozenset({
    "nfs", "nfs4", "cifs", "smb", "smb2", "smb3", "smbfs", "ncpfs", "afs", "9p", "ceph",
    "glusterfs", "lustre", "gpfs", "ocfs2", "gfs2", "beegfs", "orangefs", "davfs", "fuse", "fuseblk",
})


def _unescape(field: str) -> str:
    """Undo mountinfo's octal escapes (``\\040`` space, ``\\011`` tab, ``\\012`` newline, ``\\134`` backslash)."""
    out, i = [], 0
    while i < len(field):
        if field[i] == "\\" and i + 3 < len(field) and field[i + 1:i + 4].isdigit():
            out.append(chr(int(field[i + 1:i + 4], 8)))
            i += 4
        else:
            out.append(field[i])
            i += 1
    return "".join(out)


def mount_type(path: str | os.PathLike, mountinfo: str) -> str | None:
    """The filesystem type of the mount holding ``path`` (longest matching mount point,
    the last one mounted winning), from the text of a mountinfo file; None when no line fits."""
    target = os.path.realpath(path)
    best, best_len = None, -1
    for line in mountinfo.splitlines():
        fields = line.split()
        if "-" not in fields or len(fields) < 5:
            continue
        point = _unescape(fields[4])
        fstype = fields[fields.index("-") + 1]
        inside = target == point or target.startswith(point.rstrip("/") + "/") or point == "/"
        if inside and len(point) >= best_len:
            best, best_len = fstype, len(point)
    return best


def is_network_type(fstype: str | None) -> bool:
    return fstype is not None and (fstype in NETWORK_TYPES or fstype.startswith("fuse."))


def network_filesystem(path: str | os.PathLike, mountinfo_path: str | None = None) -> str | None:
    """The network filesystem type ``path`` lives on, None when it is local (or unknown:
    no /proc, as on macOS). ``mountinfo_path`` defaults to :data:`MOUNTINFO`."""
    try:
        text = Path(mountinfo_path or MOUNTINFO).read_text()
    except OSError:
        return None
    fstype = mount_type(path, text)
    return fstype if is_network_type(fstype) else None
