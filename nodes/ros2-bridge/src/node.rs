//! The node's I/O: the Zenoh publishers with rmw_zenoh's attachment, the liveliness tokens,
//! and the `/cmd_vel` subscriber feeding the core.

use beamflow_kit::Node;
use beamflow_messages::Twist;

use crate::{Bridge, BridgeIn, BridgeOut, Params, TOPICS, Topic, ros};

/// A 16-byte publisher id from its token (rmw_zenoh hashes the token with XXH3-128; ROS
/// uses the GID only to tell publishers apart).
fn gid(token: &str) -> [u8; 16] {
    use std::hash::{Hash, Hasher};
    let mut g = [0u8; 16];
    for (half, salt) in [(0usize, 0u8), (8, 1)] {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        (salt, token).hash(&mut h);
        g[half..half + 8].copy_from_slice(&h.finish().to_le_bytes());
    }
    g
}

pub(crate) async fn run_node(node: Node) -> anyhow::Result<()> {
    let p = Params::parse(&node.env().params).map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = node.session().clone();
    let zid = session.zid().to_string();
    let d = p.domain_id;
    let mut tokens = Vec::new();
    let node_token = ros::token(d, &zid, 0, 0, "NN", &p.node_name, None);
    tokens.push(
        session
            .liveliness()
            .declare_token(node_token)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    let wired = |port: &str| node.env().inputs.contains_key(port);
    let mut publishers = Vec::new();
    for (i, (topic, name, ty)) in TOPICS.iter().enumerate() {
        let used = match topic {
            Topic::Scan => wired("scan"),
            Topic::Map => wired("map"),
            Topic::Odom | Topic::Tf => wired("odom"),
            Topic::JointStates => wired("joints"),
        };
        if !used {
            publishers.push(None);
            continue;
        }
        let token = ros::token(
            d,
            &zid,
            0,
            10 + i as u32,
            "MP",
            &p.node_name,
            Some((name, ty)),
        );
        let g = gid(&token);
        tokens.push(
            session
                .liveliness()
                .declare_token(token)
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
        let publisher = session
            .declare_publisher(ros::data_key(d, name, ty))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        tracing::info!("bridging to {name} ({})", ty.name);
        publishers.push(Some((publisher, g, 0i64)));
    }
    let sub_token = ros::token(
        d,
        &zid,
        0,
        20,
        "MS",
        &p.node_name,
        Some(("/cmd_vel", &ros::TWIST)),
    );
    tokens.push(
        session
            .liveliness()
            .declare_token(sub_token)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    let mut cmd_out = node.output::<Twist>("cmd_vel").await?;
    let core = Bridge::new(p.joint_names.clone(), &p.base_frame);
    let mut driver = node.driver(core, move |o| match o {
        BridgeOut::CmdVel(mut t) => cmd_out.publish_now(&mut t),
        BridgeOut::Ros(topic, payload) => {
            let i = TOPICS.iter().position(|(t, _, _)| *t == topic).unwrap_or(0);
            if let Some(Some((publisher, g, seq))) = publishers.get_mut(i) {
                *seq += 1;
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as i64);
                use beamflow_kit::zenoh::Wait;
                publisher
                    .put(payload)
                    .attachment(ros::attachment(*seq, now, g))
                    .wait()
                    .map_err(|e| anyhow::anyhow!("publishing {}: {e}", TOPICS[i].1))?;
            }
            Ok(())
        }
    });
    driver.input_opt("scan", BridgeIn::Scan).await?;
    driver.input_opt("map", BridgeIn::Map).await?;
    driver.input_opt("odom", BridgeIn::Odom).await?;
    driver.input_opt("pose", BridgeIn::Pose).await?;
    driver.input_opt("joints", BridgeIn::Joints).await?;
    let feed = driver.feeder();
    let cmd_key = format!("{d}/cmd_vel/{}/*", ros::TWIST.dds);
    let _cmd_sub = session
        .declare_subscriber(cmd_key)
        .callback(move |s| {
            feed.push(BridgeIn::CmdVel(s.payload().to_bytes().into_owned()));
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let core = driver.run().await?;
    drop(tokens);
    println!(
        "ros2-bridge summary: {}",
        serde_json::to_string(&core.summary)?
    );
    Ok(())
}
