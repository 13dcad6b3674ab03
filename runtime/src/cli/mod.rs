//! The command line's layer: the resolved config ([`config`]), which composes every section
//! and hands each process the sections it needs, and the tools built on the processes: one
//! supervised training run ([`train`]), studies over methods and seeds ([`experiment`]),
//! benchmarks ([`bench`]), the long-run soak ([`soak`]), the learner-side probe ([`probe`]), figures ([`plot`]) and log
//! plots ([`review`]), and what a finished run's critic and potential tell its actor ([`values`]).

pub mod bench;
pub mod config;
pub mod experiment;
pub mod plot;
pub mod probe;
pub mod review;
pub mod soak;
pub mod train;
pub mod values;
