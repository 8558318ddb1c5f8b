//! MAPPO training.
