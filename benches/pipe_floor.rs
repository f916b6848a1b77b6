//! The floor under any loop of processes on this machine: one byte's round trip between two
//! processes over a pair of pipes, both pinned to one CPU and then to two different CPUs.
//!
//! `cargo bench --bench pipe_floor`
//!
//! The bench re-executes itself as the echo process (it reads a byte from its standard input
//! and writes it back). Nothing of Zenoh or beamflow is involved: this is the OS wake-up that a
//! process-per-node lockstep tick pays at least twice (state out, effort back), against which
//! `tracking_loop` is read.

use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::time::Duration;

use criterion::Criterion;

const ROLE: &str = "BEAMFLOW_PIPE_ECHO_CPU";

fn pin(cpu: usize) {
    // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set, and CPU_SET stays
    // inside it for the CPU indices used here (0 and 1).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

fn echo(cpu: usize) {
    pin(cpu);
    let (mut input, mut output) = (std::io::stdin().lock(), std::io::stdout().lock());
    let mut byte = [0u8; 1];
    while input.read_exact(&mut byte).is_ok() {
        if output
            .write_all(&byte)
            .and_then(|_| output.flush())
            .is_err()
        {
            break;
        }
    }
}

fn main() {
    if let Ok(cpu) = std::env::var(ROLE) {
        echo(cpu.parse().expect("cpu"));
        return;
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (name, other) in [("one CPU", 0), ("two CPUs", 1)] {
        if other >= cpus {
            println!("pipe round trip, {name}: skipped, this machine has {cpus} CPU(s)");
            continue;
        }
        pin(0);
        let mut child = Command::new(std::env::current_exe().expect("exe"))
            .env(ROLE, other.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("echo process");
        let mut to = child.stdin.take().expect("stdin");
        let mut from = child.stdout.take().expect("stdout");
        let mut byte = [7u8; 1];
        c.bench_function(&format!("pipe round trip of one byte, {name}"), |b| {
            b.iter(|| {
                to.write_all(&byte).expect("write");
                from.read_exact(&mut byte).expect("read");
            })
        });
        drop(to);
        let _ = child.wait();
    }
    c.final_summary();
}
