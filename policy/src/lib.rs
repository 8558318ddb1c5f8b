//! The InforMARL network.
