//! Data sets: synthetic scenes ([`synth`]).

pub mod synth;
