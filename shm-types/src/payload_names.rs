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

    /// Agent `i`'s sensor packet: its own state and what it senses (pub/sub,
    /// world -> agent i, every step).
    pub fn agent_senses(&self, i: usize) -> String {
        format!("{}/agent/{i}/senses", self.prefix)
    }

    /// Generation `gen` of agent `i`'s message board (blackboard: agent i's
    /// process writes, the agents that sense it read the keys they need). A
    /// restarted process creates the next generation: a killed writer keeps
    /// its entries of the old one.
    pub fn agent_board(&self, i: usize, gen: u32) -> String {
        format!("{}/agent/{i}/board/{gen}", self.prefix)
    }

    /// Agent `i`'s wake-up event (new sensor packet, neighbour messages, new weights).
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
        assert_eq!(a.agent_board(3, 1), "informarl/a/agent/3/board/1");
        assert_ne!(a.agent_senses(0), b.agent_senses(0));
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
