//! Service names of the swarm runtime, all under the run prefix
//! `informarl/{run}/...`, so that two swarms on one machine never meet.

/// Longest accepted run name.
pub const MAX_RUN_NAME: usize = 32;

/// Checks a run name: 1 to [`MAX_RUN_NAME`] characters from `[A-Za-z0-9_-]`
/// (it also becomes part of shared-memory file names).
pub fn validate_run_name(run: &str) -> Result<(), String> {
    if run.is_empty() || run.len() > MAX_RUN_NAME {
        return Err(format!("run: must be 1 to {MAX_RUN_NAME} characters, got {}", run.len()));
    }
    if let Some(c) = run.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-')) {
        return Err(format!("run: character {c:?} not allowed (use A-Z a-z 0-9 _ -)"));
    }
    Ok(())
}

/// The names of every service of one run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// Names under `informarl/{run}/`; `run` must pass [`validate_run_name`].
    pub fn new(run: &str) -> Result<Self, String> {
        validate_run_name(run)?;
        Ok(ServiceNames { prefix: format!("informarl/{run}") })
    }

    /// The common prefix `informarl/{run}`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Agent states of every step (pub/sub, world -> agents).
    pub fn frame(&self) -> String {
        format!("{}/world/frame", self.prefix)
    }

    /// Goals and obstacles, once per episode (pub/sub, one way, world -> agents).
    pub fn entities(&self) -> String {
        format!("{}/world/entities", self.prefix)
    }

    /// The world server's wake-up event (agents' actions, the trainer's weights).
    pub fn world_wake(&self) -> String {
        format!("{}/world/wake", self.prefix)
    }

    /// Actions of all agents (pub/sub, agents -> world).
    pub fn actions(&self) -> String {
        format!("{}/world/actions", self.prefix)
    }

    /// Per-step transitions (pub/sub, world -> trainer).
    pub fn transitions(&self) -> String {
        format!("{}/world/transitions", self.prefix)
    }

    /// Per-episode task metrics (pub/sub, world -> anyone).
    pub fn metrics(&self) -> String {
        format!("{}/world/metrics", self.prefix)
    }

    /// Agent `i`'s GNN message channel (pub/sub, agent i -> the agents that sense it).
    pub fn agent_messages(&self, i: usize) -> String {
        format!("{}/agent/{i}/messages", self.prefix)
    }

    /// Agent `i`'s wake-up event (new frame, neighbour messages, new weights).
    pub fn agent_wake(&self, i: usize) -> String {
        format!("{}/agent/{i}/wake", self.prefix)
    }

    /// Policy weights with a version (pub/sub, trainer -> agents and world).
    pub fn weights(&self) -> String {
        format!("{}/trainer/weights", self.prefix)
    }

    /// The trainer's wake-up event (new transitions).
    pub fn trainer_wake(&self) -> String {
        format!("{}/trainer/wake", self.prefix)
    }

    /// iceoryx2 node name of the world server.
    pub fn world_node(&self) -> String {
        format!("{}/world", self.prefix)
    }

    /// iceoryx2 node name of agent `i`'s process.
    pub fn agent_node(&self, i: usize) -> String {
        format!("{}/agent/{i}", self.prefix)
    }

    /// iceoryx2 node name of the trainer's collector.
    pub fn trainer_node(&self) -> String {
        format!("{}/trainer", self.prefix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_carry_the_run_and_differ_between_runs() {
        let a = ServiceNames::new("a").unwrap();
        let b = ServiceNames::new("b").unwrap();
        assert_eq!(a.agent_messages(3), "informarl/a/agent/3/messages");
        assert_ne!(a.frame(), b.frame());
        assert!(a.world_wake().starts_with("informarl/a/"));
    }

    #[test]
    fn bad_run_names_are_rejected_with_the_field_name() {
        for bad in ["", "a/b", "x y", &"r".repeat(33)] {
            let e = validate_run_name(bad).unwrap_err();
            assert!(e.starts_with("run:"), "{e}");
        }
        validate_run_name("run-1_A").unwrap();
    }
}
