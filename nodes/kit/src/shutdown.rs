//! Graceful stop: SIGINT, SIGTERM, or the launcher going away.

use std::time::Duration;

use tokio::sync::watch;

/// A stop flag that every task of a node can wait on.
#[derive(Debug, Clone)]
pub struct Shutdown {
    tx: watch::Sender<Option<String>>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    /// A flag that is not set.
    pub fn new() -> Self {
        Self {
            tx: watch::Sender::new(None),
        }
    }

    /// Sets the flag with a reason (the first reason wins).
    pub fn trigger(&self, reason: impl Into<String>) {
        let reason = reason.into();
        self.tx.send_if_modified(|current| {
            if current.is_none() {
                *current = Some(reason);
                true
            } else {
                false
            }
        });
    }

    /// Why the flag is set, if it is.
    pub fn reason(&self) -> Option<String> {
        self.tx.borrow().clone()
    }

    /// Whether the flag is set.
    pub fn is_set(&self) -> bool {
        self.tx.borrow().is_some()
    }

    /// Resolves once the flag is set.
    pub async fn wait(&self) {
        let mut rx = self.tx.subscribe();
        // The sender lives in `self`, so `wait_for` only ends when the flag is set.
        let _ = rx.wait_for(Option::is_some).await;
    }

    /// Sets the flag on SIGINT or SIGTERM, and when the process's parent is no longer
    /// `launcher_pid` (the launcher died; a node never outlives it).
    pub fn install(&self, launcher_pid: Option<u32>) -> anyhow::Result<()> {
        use tokio::signal::unix::{SignalKind, signal};
        for (kind, name) in [
            (SignalKind::interrupt(), "SIGINT"),
            (SignalKind::terminate(), "SIGTERM"),
        ] {
            let mut stream = signal(kind)?;
            let me = self.clone();
            tokio::spawn(async move {
                if stream.recv().await.is_some() {
                    me.trigger(format!("received {name}"));
                }
            });
        }
        if let Some(pid) = launcher_pid {
            let me = self.clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_millis(100));
                loop {
                    tick.tick().await;
                    // SAFETY: getppid has no preconditions and cannot fail.
                    let parent = unsafe { libc::getppid() };
                    if parent as u32 != pid {
                        me.trigger("the launcher is gone");
                        break;
                    }
                }
            });
        }
        Ok(())
    }
}
