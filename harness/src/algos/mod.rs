//! Learners, one file per algorithm, and the ExID teacher.

pub mod teacher;
