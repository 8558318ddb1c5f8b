//! The simulated world: K parallel multi-agent particle worlds.
