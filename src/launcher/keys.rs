//! Machine keys: how a closed scope (`--closed-scope`) reaches the daemons of other machines
//! without a password ever crossing the network.
//!
//! Each machine has a key of 256 random bits, a file `<machine>.key` (64 hex digits, mode
//! 0600) in the launcher's keys folder (`BEAMFLOW_MACHINE_KEYS`, else
//! `$XDG_CONFIG_HOME/beamflow/machines`, else `~/.config/beamflow/machines`), copied once to
//! that machine and given to its daemon (`beamflow daemon --key FILE`), as an SSH key or a
//! WireGuard key is. Every password of that machine is derived from it with HMAC-SHA256
//! (RFC 2104; FIPS 180-4), by the launcher and the daemon alike:
//!
//! - the daemon's own, user `daemon.<machine>`: `HMAC(key, "beamflow daemon <machine>")`;
//! - each node it starts, for one run: `HMAC(key, "beamflow node <nonce> <user>")`, where the
//!   nonce is the run's (128 random bits, public: it travels in the start request).
//!
//! The router holds the derived passwords in its dictionary; each side proves its own by
//! Zenoh's HMAC challenge (`launcher/secure.rs`), so neither the key nor a password is sent.
//! A node's password is good for one run only.

use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::Context;
use hmac::{Hmac, Mac};
use sha2::Sha256;

/// A machine's key.
#[derive(Clone)]
pub struct MachineKey([u8; 32]);

impl std::fmt::Debug for MachineKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MachineKey(..)")
    }
}

impl MachineKey {
    /// Reads a key file; refuses one that others may read (as `ssh` does).
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let meta =
            std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
        if meta.permissions().mode() & 0o077 != 0 {
            anyhow::bail!(
                "{} may be read by others (mode {:o}): `chmod 600` it",
                path.display(),
                meta.permissions().mode() & 0o777
            );
        }
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::parse(text.trim())
            .with_context(|| format!("{}: not a machine key (64 hex digits)", path.display()))
    }

    fn parse(hex: &str) -> anyhow::Result<Self> {
        if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            anyhow::bail!("expected 64 hex digits");
        }
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)?;
        }
        Ok(Self(key))
    }

    /// HMAC-SHA256 of `label` under this key, its first 128 bits as hex (a Zenoh password).
    fn derive(&self, label: &str) -> String {
        let mut mac = Hmac::<Sha256>::new_from_slice(&self.0).expect("HMAC takes any key length");
        mac.update(label.as_bytes());
        hex(&mac.finalize().into_bytes()[..16])
    }

    /// The tag that proves `bytes` came from a holder of this key (a start request: a daemon
    /// starts nothing a launcher without the key asks for).
    pub fn sign(&self, bytes: &[u8]) -> String {
        let mut mac = Hmac::<Sha256>::new_from_slice(&self.0).expect("HMAC takes any key length");
        mac.update(b"beamflow start ");
        mac.update(bytes);
        hex(&mac.finalize().into_bytes())
    }

    /// Whether `tag` is [`MachineKey::sign`] of `bytes` (compared in constant time).
    pub fn verify(&self, bytes: &[u8], tag: &str) -> bool {
        let Ok(tag) = (0..tag.len() / 2)
            .map(|i| u8::from_str_radix(tag.get(2 * i..2 * i + 2).unwrap_or("zz"), 16))
            .collect::<Result<Vec<u8>, _>>()
        else {
            return false;
        };
        let mut mac = Hmac::<Sha256>::new_from_slice(&self.0).expect("HMAC takes any key length");
        mac.update(b"beamflow start ");
        mac.update(bytes);
        mac.verify_slice(&tag).is_ok()
    }

    /// The password of the daemon of `machine`.
    pub fn daemon_password(&self, machine: &str) -> String {
        self.derive(&format!("beamflow daemon {machine}"))
    }

    /// The password of identity `user` in the run of `nonce`.
    pub fn node_password(&self, nonce: &str, user: &str) -> String {
        self.derive(&format!("beamflow node {nonce} {user}"))
    }
}

/// The Zenoh user name of machine `machine`'s daemon.
pub fn daemon_user(machine: &str) -> String {
    format!("daemon.{machine}")
}

/// `bytes` as lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `n` random bytes from the kernel.
pub fn random(n: usize) -> anyhow::Result<Vec<u8>> {
    let mut bytes = vec![0u8; n];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom")?;
    Ok(bytes)
}

/// The launcher's keys folder.
pub fn dir() -> PathBuf {
    if let Some(d) = std::env::var_os("BEAMFLOW_MACHINE_KEYS") {
        return PathBuf::from(d);
    }
    let config = std::env::var_os("XDG_CONFIG_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".config")))
        .unwrap_or_else(|| PathBuf::from("."));
    config.join("beamflow/machines")
}

/// The key file of `machine` in `dir`.
pub fn path(dir: &Path, machine: &str) -> PathBuf {
    dir.join(format!("{machine}.key"))
}

/// The key of `machine` from `dir`; a new one is made (and said) if it has none yet.
pub fn load_or_create(dir: &Path, machine: &str) -> anyhow::Result<MachineKey> {
    let p = path(dir, machine);
    if !p.exists() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&p)
            .with_context(|| format!("creating {}", p.display()))?;
        writeln!(f, "{}", hex(&random(32)?)).with_context(|| format!("writing {}", p.display()))?;
        println!(
            "beamflow: a new key for machine `{machine}`: {}; copy it there (mode 0600) for its daemon's --key",
            p.display()
        );
    }
    MachineKey::read(&p)
}

/// The key of every machine `df` names, from `dir` (made where missing).
pub fn of_machines(
    df: &crate::dataflow::Dataflow,
    dir: &Path,
) -> anyhow::Result<std::collections::BTreeMap<String, MachineKey>> {
    crate::launcher::remote::machines(df)
        .into_iter()
        .map(|m| Ok((m.to_owned(), load_or_create(dir, m)?)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_are_hmac_sha256_of_the_label_and_differ_by_run_and_user() {
        let key = MachineKey::parse(&"ab".repeat(32)).expect("key");
        let a = key.node_password("n1", "pid");
        assert_eq!(a.len(), 32);
        assert_ne!(a, key.node_password("n2", "pid"));
        assert_ne!(a, key.node_password("n1", "tracker"));
        assert_ne!(
            key.daemon_password("controller"),
            key.daemon_password("imaging")
        );
        let other = MachineKey::parse(&"cd".repeat(32)).expect("key");
        assert_ne!(a, other.node_password("n1", "pid"));
        // hmac.new(bytes([0xab]*32), b"beamflow daemon controller", "sha256").hexdigest()[:32]
        assert_eq!(
            key.daemon_password("controller"),
            "87073809eaa3e9e9636113cf1f07cf10"
        );
    }

    #[test]
    fn a_signed_request_verifies_only_unchanged_and_under_its_key() {
        let key = MachineKey::parse(&"ab".repeat(32)).expect("key");
        let other = MachineKey::parse(&"cd".repeat(32)).expect("key");
        let tag = key.sign(b"start pid");
        assert!(key.verify(b"start pid", &tag));
        assert!(!key.verify(b"start pie", &tag));
        assert!(!other.verify(b"start pid", &tag));
        assert!(!key.verify(b"start pid", &tag[..62]));
        assert!(!key.verify(b"start pid", "not hex at all"));
    }

    #[test]
    fn a_key_file_others_may_read_or_that_is_not_a_key_is_refused() {
        let d = tempfile::tempdir().expect("tempdir");
        let k = load_or_create(d.path(), "controller").expect("new key");
        let again = load_or_create(d.path(), "controller").expect("same key");
        assert_eq!(k.daemon_password("x"), again.daemon_password("x"));
        let p = path(d.path(), "controller");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).expect("chmod");
        let e = MachineKey::read(&p).expect_err("readable by others");
        assert!(e.to_string().contains("chmod 600"), "{e}");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        std::fs::write(&p, "not a key\n").expect("write");
        assert!(MachineKey::read(&p).is_err());
    }
}
