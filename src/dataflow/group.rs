//! The plan of a process shared by several nodes (`group:`, `--one-process`).

use beamflow_kit::{NodeEnv, ZenohScope};

use super::{Dataflow, NodeDecl, NodePlan, Restart};

impl Dataflow {
    /// The plan of one process running `decls` (a `group:`, named `name`): the members' plans,
    /// with the restart policy they share (`never` unless all agree), the fewest restarts any
    /// allows, every variable of their `env:`, and the union of their CPU sets (any CPU if one
    /// of them has none). When all members are pinned and their CPU sets differ, each member's
    /// `lane_cpu` is the first CPU of its set: its callbacks run on that CPU's delivery thread.
    pub fn plan_group(
        &self,
        name: &str,
        decls: &[&NodeDecl],
        zenoh: &ZenohScope,
    ) -> Option<NodePlan> {
        let plans: Vec<NodePlan> = decls
            .iter()
            .map(|d| self.plan_node(d, zenoh))
            .collect::<Option<_>>()?;
        let first = plans.first()?.clone();
        let restart = if plans.iter().all(|p| p.restart == first.restart) {
            first.restart
        } else {
            Restart::Never
        };
        let cpu_affinity = plans
            .iter()
            .map(|p| p.cpu_affinity.clone())
            .collect::<Option<Vec<_>>>()
            .map(|sets| {
                let mut all: Vec<usize> = sets.into_iter().flatten().collect();
                all.sort_unstable();
                all.dedup();
                all
            });
        // Members pinned to different CPUs: each runs on the delivery thread of its first CPU
        // (its lane, beamflow_kit's `inline`), so the process keeps the dataflow's placement.
        let sets: Vec<Option<&Vec<usize>>> =
            plans.iter().map(|p| p.cpu_affinity.as_ref()).collect();
        let lanes = sets.iter().all(|s| s.is_some_and(|s| !s.is_empty()))
            && sets.windows(2).any(|w| w[0] != w[1]);
        let extra_env = plans.iter().flat_map(|p| p.extra_env.clone()).collect();
        let max_restarts = plans.iter().map(|p| p.max_restarts).min().unwrap_or(0);
        let members = plans
            .into_iter()
            .map(|p| NodeEnv {
                lane_cpu: if lanes {
                    p.cpu_affinity.as_ref().and_then(|s| s.first().copied())
                } else {
                    None
                },
                ..p.env
            })
            .collect();
        Some(NodePlan {
            id: name.to_owned(),
            start: first.start.clone(),
            env: first.env.clone(),
            extra_env,
            restart,
            max_restarts,
            cpu_affinity,
            terminal: false,
            machine: first.machine.clone(),
            members,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_CPUS: &str = "nodes:\n  - id: plant\n    node: arm-plant\n    cpu_affinity: [0]\n    params: { model: m.yaml }\n    inputs: { effort: pid/effort }\n  - id: pid\n    node: joint-pid\n    cpu_affinity: [0]\n    params: { model: m.yaml }\n    inputs: { state: plant/state, setpoint: judge/setpoint }\n  - id: judge\n    node: ik-tracker\n    cpu_affinity: [1, 0]\n    params: { model: m.yaml }\n    inputs: { state: plant/state, target: plant/state }\n";

    fn members(text: &str) -> Vec<(String, Option<usize>)> {
        let df: Dataflow = serde_yaml_ng::from_str(text).expect("yaml");
        let decls: Vec<&NodeDecl> = df.nodes.iter().collect();
        let plan = df
            .plan_group("all", &decls, &ZenohScope::Default)
            .expect("plan");
        plan.members
            .into_iter()
            .map(|m| (m.id, m.lane_cpu))
            .collect()
    }

    /// Members pinned to different CPUs each get the lane of their first CPU; the process
    /// keeps the union of the CPUs.
    #[test]
    fn members_pinned_apart_get_the_lane_of_their_first_cpu() {
        assert_eq!(
            members(TWO_CPUS),
            [
                ("plant".to_owned(), Some(0)),
                ("pid".to_owned(), Some(0)),
                ("judge".to_owned(), Some(1)),
            ]
        );
    }

    /// All on one CPU set, or one member unpinned: no lanes, one delivery thread as before.
    #[test]
    fn members_on_one_cpu_set_or_unpinned_share_one_lane() {
        let same = TWO_CPUS.replace("cpu_affinity: [1, 0]", "cpu_affinity: [0]");
        assert!(members(&same).iter().all(|(_, lane)| lane.is_none()));
        let unpinned = TWO_CPUS.replace("    cpu_affinity: [1, 0]\n", "");
        assert!(members(&unpinned).iter().all(|(_, lane)| lane.is_none()));
    }
}
