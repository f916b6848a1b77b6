//! The keyboard: handing the launcher's terminal to the one node that drives by hand.
//!
//! A shell gives a job the terminal by making the job's process group the terminal's
//! *foreground* group (`tcsetpgrp`); only that group may read keys, and Ctrl-C goes to it
//! (POSIX, "General Terminal Interface", 11.1.4). The launcher starts every node in its own
//! process group, so a node reading the terminal from a background group is stopped or gets
//! `EIO`. For the node that asks for the keyboard, the launcher does what a job-control shell
//! does: the child puts its new group in the foreground before it execs, and the launcher takes
//! the terminal back, with the modes it had, when the node ends, when the run ends, on Ctrl-C
//! and on SIGTERM. If the launcher is killed outright, the node is sent SIGTERM
//! (`PR_SET_PDEATHSIG`) and restores its own modes, and the shell takes back its terminal when
//! its job ends.

use std::os::fd::RawFd;
use std::sync::Mutex;

const STDIN: RawFd = libc::STDIN_FILENO;

/// Why the launcher cannot hand its keyboard over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoKeyboard {
    /// Standard input is a pipe, a file or `/dev/null` (CI, a script).
    NotATerminal,
    /// Standard input is a terminal, but the launcher is not its foreground job (`&`).
    Background,
}

impl NoKeyboard {
    /// What the user is told, and what the node gets instead.
    pub fn explain(self, node: &str) -> String {
        match self {
            NoKeyboard::NotATerminal => format!(
                "node `{node}` wants the keyboard, but standard input is not a terminal: it reads \
                 its keys from the launcher's standard input as it is (a pipe or a file, e.g. \
                 `printf wwwww | beamflow run …`; nothing from /dev/null). To drive by hand, \
                 start the run in a terminal"
            ),
            NoKeyboard::Background => format!(
                "node `{node}` wants the keyboard, but the launcher is not the terminal's \
                 foreground job (started with `&`?): it gets no keys. Bring the run to the \
                 foreground (`fg`) before it starts, or start it without `&`"
            ),
        }
    }
}

/// The launcher's terminal, on standard input, while one node may hold it.
pub struct Keyboard {
    saved: libc::termios,
    launcher_group: libc::pid_t,
    /// The group holding the terminal now, if not the launcher's.
    lent_to: Mutex<Option<libc::pid_t>>,
}

impl Keyboard {
    /// The terminal on standard input, if the launcher is its foreground job.
    pub fn claim() -> Result<Self, NoKeyboard> {
        // SAFETY: isatty, tcgetpgrp, getpgrp and tcgetattr take a descriptor and plain data;
        // tcgetattr fills the zeroed termios it is given.
        unsafe {
            if libc::isatty(STDIN) != 1 {
                return Err(NoKeyboard::NotATerminal);
            }
            let launcher_group = libc::getpgrp();
            if libc::tcgetpgrp(STDIN) != launcher_group {
                return Err(NoKeyboard::Background);
            }
            let mut saved: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(STDIN, &mut saved) != 0 {
                return Err(NoKeyboard::NotATerminal);
            }
            Ok(Self {
                saved,
                launcher_group,
                lent_to: Mutex::new(None),
            })
        }
    }

    /// Notes that the child whose group is `group` now holds the terminal (it took it itself,
    /// before exec: [`take_foreground_in_child`]).
    pub fn lent(&self, group: libc::pid_t) {
        if let Ok(mut l) = self.lent_to.lock() {
            *l = Some(group);
        }
    }

    /// Takes the terminal back from the node: the launcher's group in the foreground, the
    /// modes as they were before the run. Idempotent.
    pub fn take_back(&self) {
        let Ok(mut lent) = self.lent_to.lock() else {
            return;
        };
        if lent.take().is_none() {
            return;
        }
        with_sigttou_blocked(|| {
            // SAFETY: tcsetpgrp and tcsetattr on standard input with a group id and the termios
            // read in `claim`; SIGTTOU is blocked so a background caller is not stopped.
            unsafe {
                libc::tcsetpgrp(STDIN, self.launcher_group);
                libc::tcsetattr(STDIN, libc::TCSADRAIN, &self.saved);
            }
        });
    }
}

impl Drop for Keyboard {
    fn drop(&mut self) {
        self.take_back();
    }
}

/// Runs `f` with SIGTTOU blocked in this thread: a background process that changes the
/// terminal is otherwise stopped by it (the kernel spares a caller that blocks it). Only
/// async-signal-safe calls, so a child may use it between fork and exec.
fn with_sigttou_blocked(f: impl FnOnce()) {
    // SAFETY: sigemptyset/sigaddset fill a zeroed set; pthread_sigmask swaps this thread's mask
    // and the old one is put back.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        let mut old: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGTTOU);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, &mut old);
        f();
        libc::pthread_sigmask(libc::SIG_SETMASK, &old, std::ptr::null_mut());
    }
}

/// In the child, between fork and exec, after it moved into its own process group: puts that
/// group in the terminal's foreground, as a job-control shell's child does. Only
/// async-signal-safe calls.
///
/// # Safety
/// Call only between fork and exec.
pub unsafe fn take_foreground_in_child() -> std::io::Result<()> {
    let mut r = 0;
    // SAFETY: getpgrp and tcsetpgrp are async-signal-safe and take plain data; so are the
    // signal-mask calls of `with_sigttou_blocked`.
    with_sigttou_blocked(|| r = unsafe { libc::tcsetpgrp(STDIN, libc::getpgrp()) });
    if r != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}
