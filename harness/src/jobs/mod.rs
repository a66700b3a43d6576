//! Jobs: the work behind the commands, as library functions that `cli` (after parsing and
//! resolving its arguments), `sweep`, `report` and `bench` all call. Nothing here parses
//! arguments or prints a result line; each job writes its output folder whole or not at all.

pub mod actions;
pub mod datasets;
pub mod dynamics;
pub mod plots;
pub mod records;
pub mod teacher;
pub mod train;
