//! End to end: a run's scope is closed to strangers (issue 16). The shipped tracking dataflow
//! runs in lockstep; the test plays the intruder of the issue, over real Zenoh sessions:
//!
//! - with no credentials, and with a node's user name but a wrong password: it cannot join;
//! - with the valid credentials of another node (the plant's, which reads only `pid/effort`):
//!   it joins, but receives nothing of the patient's target, and its garbage on the PID's
//!   `effort` key never reaches the plant;
//! - the controls, which show the test can fail: the same garbage with the PID's own
//!   credentials is counted by the plant (20 of 20), and the tools' credentials read the target.

mod common;

use std::path::Path;
use std::time::Duration;

use beamflow_messages::{NodeStats, decode};
use common::*;

/// A client of `endpoint` with `user` and `password`, or no credentials.
fn client(endpoint: &str, credentials: Option<(&str, &str)>) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").expect("mode");
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .expect("connect");
    c.insert_json5("scouting/multicast/enabled", "false")
        .expect("scouting");
    if let Some((user, password)) = credentials {
        c.insert_json5("transport/auth/usrpwd/user", &format!("\"{user}\""))
            .expect("user");
        c.insert_json5("transport/auth/usrpwd/password", &format!("\"{password}\""))
            .expect("password");
    }
    c
}

/// The password in a run's Zenoh config file.
fn password_of(config: &Path) -> String {
    let text = std::fs::read_to_string(config).expect("config");
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["transport"]["auth"]["usrpwd"]["password"]
        .as_str()
        .expect("password")
        .to_owned()
}

/// Samples that reach a subscriber of `key` on `session` within `window`.
async fn count(session: &zenoh::Session, key: &str, window: Duration) -> usize {
    let sub = session.declare_subscriber(key).await.expect("subscribe");
    let deadline = tokio::time::Instant::now() + window;
    let mut n = 0;
    while let Ok(Ok(_)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        n += 1;
    }
    n
}

/// The plant's count of rejected samples on `effort`, from its next stats.
async fn rejected(
    stats: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> u64 {
    // Stats go out at 1 Hz: drain what is queued, then take a fresh one.
    while let Ok(Some(_)) = stats.try_recv() {}
    let sample = tokio::time::timeout(Duration::from_secs(10), stats.recv_async())
        .await
        .expect("plant stats in time")
        .expect("sample");
    let st: NodeStats =
        decode(&sample.encoding().to_string(), &sample.payload().to_bytes()).expect("stats");
    st.port("effort").map(|p| p.rejected).unwrap_or(0)
}

/// 20 samples of garbage (not CBOR) on the PID's effort key, from `session`.
async fn garbage(session: &zenoh::Session) {
    for _ in 0..20 {
        session
            .put("tracking/pid/effort", b"\xff\x00 not cbor".to_vec())
            .encoding("application/cbor;beamflow/JointEffort/v1")
            .await
            .expect("put");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn strangers_cannot_join_and_another_nodes_credentials_cannot_read_or_put() {
    let s = Scratch::new();
    let file = s.write("flow.yaml", &shipped_dataflow_in(&s, "tracking.yaml"));
    let mut run = Running::start(
        &file,
        &["--closed-scope", "--for", "600s", "--timeout", "300s"],
    );
    let endpoint = run.endpoint();
    let tools = join_with(&run.tools_config()).await;
    let stats = tools
        .declare_subscriber("tracking/@beamflow/plant/stats")
        .await
        .expect("sub");
    assert_eq!(
        rejected(&stats).await,
        0,
        "the plant is up, nothing rejected"
    );

    // The credentials folder and each file in it are the user's alone.
    let plant_config = run.config_of("plant");
    let mode = |p: &Path| {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(p).expect("metadata").permissions().mode() & 0o777
    };
    assert_eq!(mode(plant_config.parent().expect("dir")), 0o700);
    assert_eq!(mode(&plant_config), 0o600);
    assert_eq!(mode(&plant_config.with_file_name("passwords")), 0o600);

    // No credentials, then the PID's user name with a wrong password: refused.
    let none = zenoh::open(client(&endpoint, None)).await;
    assert!(none.is_err(), "a client without credentials joined");
    let wrong = zenoh::open(client(&endpoint, Some(("pid", "0123456789abcdef")))).await;
    assert!(wrong.is_err(), "a client with a wrong password joined");
    // The PID's own password is accepted: the refusals above were for the credentials.
    let pid_password = password_of(&run.config_of("pid"));
    let right = zenoh::open(client(&endpoint, Some(("pid", &pid_password))))
        .await
        .expect("the PID's own credentials join");

    // Valid credentials of another node: the plant's (it reads only `pid/effort`). The
    // router enforces the list; the intruder's own config holds none.
    let plant = join_with(&plant_config).await;
    let window = Duration::from_secs(2);
    let (stolen, seen) = tokio::join!(
        count(&plant, "tracking/target/truth", window),
        count(&tools, "tracking/target/truth", window)
    );
    println!(
        "target/truth in {window:?}: {stolen} to the plant's credentials, {seen} to the tools'"
    );
    assert_eq!(
        stolen, 0,
        "the plant's credentials read the patient's target"
    );
    assert!(
        seen > 10,
        "control: the tools read the target ({seen} samples)"
    );
    garbage(&plant).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after_plant = rejected(&stats).await;
    garbage(&tools).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after_tools = rejected(&stats).await;
    // Control: the PID's own credentials may put there, and the plant counts the garbage.
    garbage(&right).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after_pid = rejected(&stats).await;
    println!(
        "garbage on pid/effort rejected by the plant: {after_plant} after the plant's credentials, {after_tools} after the tools', {after_pid} after the PID's"
    );
    assert_eq!(
        after_plant, 0,
        "a put with the plant's credentials reached the plant"
    );
    assert_eq!(
        after_tools, 0,
        "a put with the tools' credentials reached the plant"
    );
    assert_eq!(after_pid, 20, "control: the PID's garbage is counted");

    run.signal(libc::SIGINT);
    assert_eq!(
        run.wait(Duration::from_secs(60)),
        Some(0),
        "{}",
        run.stderr()
    );
    assert!(
        !plant_config.parent().expect("dir").exists(),
        "the credentials are removed at the end of the run"
    );
}
