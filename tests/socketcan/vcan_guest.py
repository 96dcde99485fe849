"""Real SocketCAN on a kernel without AF_CAN: run a command in a qemu guest that has ``vcan0``.

This machine's kernel has no AF_CAN; a Debian guest kernel has. The guest is a qemu TCG machine
(software emulation: slow, functional checks only, never timing; a KVM guest hung at boot here),
with no network (``-nic none``), booting a Debian ``linux-image-*-amd64`` kernel and a busybox
initramfs whose ``/init``:

1. loads the modules for virtio-pci, 9p over virtio, CAN, CAN raw and vcan (their dependency
   closure, in dependency order, read from each ``.ko``'s ``.modinfo``);
2. mounts the host's root read-only over 9p (``hostroot``) at ``/host`` and a writable exchange
   directory (``xchg``, a fresh host temp dir) at ``/host/tmp/xchg`` (``/host/tmp`` is a tmpfs;
   so is ``/host/dev/shm``, which Zenoh's shared-memory transport needs);
3. ``ip link add dev vcan0 type vcan && ip link set up vcan0``;
4. chroots into ``/host`` and runs ``/tmp/xchg/cmd.sh`` there — the project's own Python, from the
   host's own files — with stdout, stderr and the exit code written to the exchange directory;
5. powers off.

Build products are cached under ``~/.cache/tarc-hil/vcan-guest/`` (``kernel-<release>/``: the
kernel image and the modules the guest loads; ``initramfs-*.cpio``; override the root with
``TARC_HIL_CACHE``); the kernel package is fetched once with
``apt-get download`` (name from ``apt-cache depends linux-image-amd64``) and unpacked with
``dpkg -x``. Host requirements (Debian packages): ``qemu-system-x86`` (``qemu-system-x86_64``),
``busybox-static`` (a statically linked ``/bin/busybox``), and apt/dpkg with a package list
(``apt-get update``). Missing pieces raise :class:`GuestUnavailable` naming what to install.

Command line: ``python -m tests.socketcan.vcan_guest [--timeout S] -- CMD ...`` runs CMD in the
guest (cwd: the current directory) and prints its output, the exit code and the wall time.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

CACHE_ROOT = Path(os.environ.get("TARC_HIL_CACHE", Path.home() / ".cache" / "tarc-hil")) / "vcan-guest"
WANTED_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can_raw", "vcan")
"""Modules the guest needs; their dependencies are added (virtio_ring, virtio, netfs, fscache, ...)."""
KERNEL_META_PACKAGE = "linux-image-amd64"
QEMU = "qemu-system-x86_64"
BUSYBOX_CANDIDATES = ("/bin/busybox", "/usr/bin/busybox")
INIT_VERSION = "5"
"""Bumped whenever the init script or the initramfs layout changes (part of the cache key)."""
DEFAULT_TIMEOUT_S = 300.0
GUEST_MEMORY_MB = 1024


class GuestUnavailable(RuntimeError):
    """The guest cannot be built or booted here; the message names what is missing and the fix."""


class GuestError(RuntimeError):
    """The guest booted but did not produce a result (timeout, crash); carries the console log."""

    def __init__(self, message: str, console: str) -> None:
        super().__init__(f"{message}\n--- guest console (last 3000 characters) ---\n{console[-3000:]}")
        self.console = console


@dataclass(frozen=True)
class GuestResult:
    """What a command run in the guest left: exit code, its stdout/stderr, the console, wall time."""

    returncode: int
    stdout: str
    stderr: str
    console: str
    wall_s: float


@dataclass(frozen=True)
class GuestImage:
    """A bootable guest: kernel image and initramfs (both cached files)."""

    kernel: Path
    initramfs: Path
    release: str


# ---------------------------------------------------------------------------------------------
# requirements

def find_busybox() -> Path:
    """A statically linked busybox (package busybox-static), else GuestUnavailable."""
    for cand in BUSYBOX_CANDIDATES:
        path = Path(cand)
        if path.is_file():
            if _elf_is_static(path):
                return path
            raise GuestUnavailable(f"{path} is dynamically linked; the initramfs needs a static busybox: "
                                   "apt-get install busybox-static")
    raise GuestUnavailable("no busybox found (" + ", ".join(BUSYBOX_CANDIDATES) + "): apt-get install busybox-static")


def find_qemu() -> Path:
    """qemu-system-x86_64 on PATH (package qemu-system-x86), else GuestUnavailable."""
    found = shutil.which(QEMU)
    if found is None:
        raise GuestUnavailable(f"{QEMU} not found on PATH: apt-get install qemu-system-x86")
    return Path(found)


def _elf_is_static(path: Path) -> bool:
    """True if the ELF file has no PT_INTERP program header (no dynamic loader)."""
    with path.open("rb") as f:
        head = f.read(64)
        if head[:4] != b"\x7fELF" or head[4] != 2:  # 64-bit only
            return False
        phoff, = struct.unpack_from("<Q", head, 32)
        phentsize, phnum = struct.unpack_from("<HH", head, 54)
        f.seek(phoff)
        table = f.read(phentsize * phnum)
    return all(struct.unpack_from("<I", table, i * phentsize)[0] != 3 for i in range(phnum))  # PT_INTERP = 3


def _modinfo_depends(ko: Path) -> list[str]:
    """The ``depends=`` entry of a kernel module's ``.modinfo`` ELF section (names, may be empty)."""
    data = ko.read_bytes()
    if data[:4] != b"\x7fELF":
        raise GuestUnavailable(f"{ko} is not an ELF kernel module (compressed modules are not supported)")
    shoff, = struct.unpack_from("<Q", data, 40)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 58)

    def section(i: int) -> tuple[int, int, int]:
        name, _type, _flags, _addr, offset, size = struct.unpack_from("<IIQQQQ", data, shoff + i * shentsize)
        return name, offset, size

    _n, str_off, _s = section(shstrndx)
    for i in range(shnum):
        name_off, offset, size = section(i)
        end = data.index(b"\0", str_off + name_off)
        if data[str_off + name_off:end] == b".modinfo":
            for entry in data[offset:offset + size].split(b"\0"):
                if entry.startswith(b"depends="):
                    value = entry[len(b"depends="):].decode()
                    return [d for d in value.split(",") if d]
            return []
    return []


def module_load_order(modules_dir: Path, wanted: tuple[str, ...] = WANTED_MODULES) -> list[Path]:
    """The .ko files for ``wanted`` and their dependencies, each after everything it depends on."""
    index: dict[str, Path] = {}
    for ko in modules_dir.rglob("*.ko"):
        index[ko.name[:-3].replace("-", "_")] = ko
    order: list[Path] = []
    done: set[str] = set()

    def visit(name: str, chain: tuple[str, ...]) -> None:
        key = name.replace("-", "_")
        if key in done:
            return
        if key in chain:
            raise GuestUnavailable(f"module dependency cycle: {' -> '.join(chain + (key,))}")
        ko = index.get(key)
        if ko is None:
            raise GuestUnavailable(f"kernel module {name!r} not found under {modules_dir} "
                                   "(is it built in? then drop it from WANTED_MODULES)")
        for dep in _modinfo_depends(ko):
            visit(dep, chain + (key,))
        done.add(key)
        order.append(ko)

    for name in wanted:
        visit(name, ())
    return order


# ---------------------------------------------------------------------------------------------
# building

def _run(cmd: list[str], cwd: Path | None = None, what: str = "") -> str:
    try:
        done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600, check=False)
    except FileNotFoundError as exc:
        raise GuestUnavailable(f"{cmd[0]} not found ({what or 'needed to build the guest'})") from exc
    if done.returncode != 0:
        raise GuestUnavailable(f"{' '.join(cmd)} failed (exit {done.returncode}): {done.stderr.strip()[-500:]}")
    return done.stdout


def kernel_package_name() -> str:
    """The versioned kernel package behind linux-image-amd64, e.g. linux-image-6.1.0-58-amd64."""
    out = _run(["apt-cache", "depends", KERNEL_META_PACKAGE], what="apt-cache, to find the kernel package")
    for line in out.splitlines():
        line = line.strip()
        if line.startswith("Depends:") and "linux-image-" in line:
            return line.split(":", 1)[1].strip()
    raise GuestUnavailable(f"apt-cache depends {KERNEL_META_PACKAGE} names no kernel package "
                           "(run apt-get update first)")


def _kernel_files(cache: Path) -> tuple[Path, str, list[Path]]:
    """(vmlinuz, release, modules in load order), cached under ``cache/kernel-<release>/``.

    The kernel package is fetched and unpacked once into a temporary directory; only the kernel
    image and the modules the guest loads are kept (about 15 MB of the package's 400).
    """
    for done in sorted(cache.glob("kernel-*/modules.order")):
        kdir = done.parent
        kernels = sorted(kdir.glob("vmlinuz-*"))
        if kernels:
            order = [kdir / name for name in done.read_text().split()]
            if all(p.is_file() for p in order):
                return kernels[-1], kernels[-1].name[len("vmlinuz-"):], order
    package = os.environ.get("TARC_VCAN_KERNEL_DEB")
    tmp = Path(tempfile.mkdtemp(prefix="unpack-", dir=cache))
    try:
        if package:
            deb = Path(package)
            if not deb.is_file():
                raise GuestUnavailable(f"TARC_VCAN_KERNEL_DEB={package!r} is not a file")
        else:
            name = kernel_package_name()
            _run(["apt-get", "download", name], cwd=tmp, what=f"apt-get download {name}")
            debs = sorted(tmp.glob("*.deb"))
            if not debs:
                raise GuestUnavailable(f"apt-get download {name} left no .deb in {tmp}")
            deb = debs[0]
        root = tmp / "root"
        _run(["dpkg", "-x", str(deb), str(root)], what="dpkg -x")
        kernels = sorted((root / "boot").glob("vmlinuz-*"))
        if not kernels:
            raise GuestUnavailable(f"no boot/vmlinuz-* in {deb}")
        release = kernels[-1].name[len("vmlinuz-"):]
        order = module_load_order(root / "lib" / "modules" / release / "kernel")
        staging = tmp / "keep"
        staging.mkdir()
        shutil.copy2(kernels[-1], staging / kernels[-1].name)
        for ko in order:
            shutil.copy2(ko, staging / ko.name)
        (staging / "modules.order").write_text("\n".join(ko.name for ko in order) + "\n")
        kdir = cache / f"kernel-{release}"
        if kdir.exists():
            shutil.rmtree(kdir)
        staging.rename(kdir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return kdir / kernels[-1].name, release, [kdir / ko.name for ko in order]


INIT_SCRIPT = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
say() { echo "tarc-guest: $*" > /dev/console; }
fail() { say "FAILED: $*"; poweroff -f; }
for m in $(cat /modules.order); do
    insmod "/lib/modules/$m" || fail "insmod $m"
done
mkdir -p /host
mount -t 9p -o trans=virtio,version=9p2000.L,ro,msize=262144 hostroot /host || fail "mount hostroot"
mount -t proc proc /host/proc || fail "mount /host/proc"
mount -t sysfs sysfs /host/sys || fail "mount /host/sys"
mount -t devtmpfs devtmpfs /host/dev || fail "mount /host/dev"
mkdir -p /host/dev/shm
mount -t tmpfs tmpfs /host/dev/shm || fail "mount /host/dev/shm"
mount -t tmpfs tmpfs /host/tmp || fail "mount /host/tmp"
mkdir -p /host/tmp/xchg
mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 xchg /host/tmp/xchg || fail "mount xchg"
ip link set lo up
ip link add dev vcan0 type vcan || fail "ip link add vcan0"
ip link set up vcan0 || fail "ip link set up vcan0"
say "vcan0 up; running the command"
chroot /host /bin/sh /tmp/xchg/cmd.sh > /host/tmp/xchg/stdout 2> /host/tmp/xchg/stderr
echo $? > /host/tmp/xchg/rc
sync
say "command done"
poweroff -f
"""


def _newc(entries: list[tuple[str, int, bytes]]) -> bytes:
    """An uncompressed cpio archive in the kernel's 'newc' format: (path, mode, data) entries."""
    out = bytearray()

    def pad4() -> None:
        out.extend(b"\0" * (-len(out) % 4))

    for ino, (path, mode, data) in enumerate(entries + [("TRAILER!!!", 0, b"")], start=1):
        name = path.encode() + b"\0"
        fields = (ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(name), 0)
        out.extend(b"070701" + b"".join(f"{v:08X}".encode() for v in fields))
        out.extend(name)
        pad4()
        out.extend(data)
        pad4()
    return bytes(out)


def build_image(cache_root: Path = CACHE_ROOT) -> GuestImage:
    """The kernel and initramfs, built (or taken from the cache) — GuestUnavailable if impossible."""
    busybox = find_busybox()
    find_qemu()
    cache_root.mkdir(parents=True, exist_ok=True)
    kernel, release, order = _kernel_files(cache_root)
    bb = busybox.read_bytes()
    key = hashlib.sha256(INIT_VERSION.encode() + INIT_SCRIPT.encode() + bb
                         + "".join(p.name for p in order).encode() + release.encode()).hexdigest()[:16]
    initramfs = cache_root / f"initramfs-{release}-{key}.cpio"
    if not initramfs.exists():
        entries: list[tuple[str, int, bytes]] = [(d, 0o040755, b"") for d in
                                                 ("bin", "dev", "proc", "sys", "lib", "lib/modules")]
        entries.append(("bin/busybox", 0o100755, bb))
        entries.append(("init", 0o100755, INIT_SCRIPT.encode()))
        entries.extend((f"lib/modules/{ko.name}", 0o100644, ko.read_bytes()) for ko in order)
        entries.append(("modules.order", 0o100644, "\n".join(ko.name for ko in order).encode() + b"\n"))
        tmp = initramfs.with_suffix(".tmp")
        tmp.write_bytes(_newc(entries))
        tmp.rename(initramfs)
    return GuestImage(kernel=kernel, initramfs=initramfs, release=release)


# ---------------------------------------------------------------------------------------------
# running

def run_in_guest(command: list[str] | str, *, cwd: str | Path | None = None, env: dict[str, str] | None = None,
                 timeout_s: float = DEFAULT_TIMEOUT_S, image: GuestImage | None = None) -> GuestResult:
    """Boot the guest, run ``command`` (argv list or a shell string) there with vcan0 up; its result.

    The command runs as root in a chroot of the host's root (read-only, ``/tmp`` a tmpfs), in
    ``cwd`` (default: the current directory), with ``env`` added to a minimal environment (PATH
    and HOME from this process, PYTHONDONTWRITEBYTECODE=1). Raises GuestUnavailable (cannot
    build/boot here) or GuestError (no result within ``timeout_s``, console attached).
    """
    image = image or build_image()
    qemu = find_qemu()
    workdir = Path(cwd or os.getcwd()).resolve()
    shell_cmd = command if isinstance(command, str) else shlex.join(command)
    base_env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": "/tmp", "PYTHONDONTWRITEBYTECODE": "1",
                "LANG": "C.UTF-8"}
    base_env.update(env or {})
    lines = ["set -u", f"cd {shlex.quote(str(workdir))} || exit 97"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in base_env.items()]
    lines.append(shell_cmd)
    with tempfile.TemporaryDirectory(prefix="tarc-vcan-") as xchg:
        xdir = Path(xchg)
        (xdir / "cmd.sh").write_text("\n".join(lines) + "\n")
        argv = [str(qemu), "-accel", "tcg", "-cpu", "max", "-m", str(GUEST_MEMORY_MB), "-nographic", "-no-reboot",
                "-nic", "none", "-kernel", str(image.kernel), "-initrd", str(image.initramfs),
                "-append", "console=ttyS0 quiet panic=-1",
                "-virtfs", "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
                "-virtfs", f"local,path={xdir},mount_tag=xchg,security_model=none,multidevs=remap"]
        t0 = time.monotonic()
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
        _RUNNING.add(proc)
        try:
            console_b, _ = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _stop(proc)
            console_b = proc.stdout.read() if proc.stdout else b""
            raise GuestError(f"guest gave no result within {timeout_s} s (qemu stopped)",
                             console_b.decode(errors="replace")) from None
        finally:
            _RUNNING.discard(proc)
        wall = time.monotonic() - t0
        console = console_b.decode(errors="replace")
        rc_file = xdir / "rc"
        if not rc_file.exists():
            raise GuestError(f"guest powered off without running the command (qemu exit {proc.returncode})", console)
        return GuestResult(returncode=int(rc_file.read_text().strip()),
                           stdout=(xdir / "stdout").read_text(errors="replace"),
                           stderr=(xdir / "stderr").read_text(errors="replace"),
                           console=console, wall_s=wall)


_RUNNING: set[subprocess.Popen[bytes]] = set()
"""The guests booted by ``run_in_guest`` that have not ended yet (qemu runs in its own session, so a
signal to the caller's process group does not reach it)."""


def stop_running_guests() -> None:
    """Stop every guest still running (a caller that gives up early: a test session ending)."""
    for proc in list(_RUNNING):
        _stop(proc)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM qemu (our own child), then SIGKILL if it does not exit within 5 s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run a command in a qemu guest with vcan0 up.")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="seconds (default %(default)s)")
    parser.add_argument("--build-only", action="store_true", help="build/cache the image and print its paths")
    parser.add_argument("command", nargs="*", help="the command (after --)")
    args = parser.parse_args(argv)
    try:
        t0 = time.monotonic()
        image = build_image()
        build_s = time.monotonic() - t0
        print(f"image: kernel {image.kernel} initramfs {image.initramfs} (ready in {build_s:.1f} s)")
        if args.build_only:
            return 0
        if not args.command:
            parser.error("a command is required (after --)")
        result = run_in_guest(args.command, timeout_s=args.timeout, image=image)
    except GuestUnavailable as exc:
        print(f"guest unavailable: {exc}", file=sys.stderr)
        return 3
    except GuestError as exc:
        print(f"guest error: {exc}", file=sys.stderr)
        return 4
    sys.stdout.write(result.stdout)
    sys.stderr.write(result.stderr)
    print(f"guest: exit {result.returncode}, boot + command {result.wall_s:.1f} s wall")
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
