"""Run a command with the faccessat2 system call answering ENOSYS (a seccomp filter), for proot.

proot 5.1.0 (Debian bookworm) does not know faccessat2 (Linux 5.8), so it passes
the call through with the guest's path untranslated: under ``proot -q qemu``,
``os.access("/work/logs", W_OK)`` asks the host about the host's /work/logs,
not the root's (qemu's static glibc tries faccessat2 first for every access()).
With faccessat2 answering ENOSYS, glibc falls back to faccessat, which proot
translates. Everything else is allowed; the filter's bad-architecture action
is "allow" too, because proot voids syscalls by rewriting their number to one
libseccomp's x32 check would otherwise kill. The filter applies to this
process and its children only: nothing on the host changes.

Needs Debian's python3-seccomp (libseccomp's bindings) for the host's
/usr/bin/python3. Usage: /usr/bin/python3 aarch64_no_faccessat2.py CMD [ARGS...]
"""

import errno
import os
import sys

import seccomp

f = seccomp.SyscallFilter(defaction=seccomp.ALLOW)
f.set_attr(seccomp.Attr.ACT_BADARCH, seccomp.ALLOW)
f.add_rule(seccomp.ERRNO(errno.ENOSYS), "faccessat2")
f.load()
os.execvp(sys.argv[1], sys.argv[1:])
