//! `trainer::data`'s readers: the very source files of the trainer's SemanticKITTI/POSS and
//! nuScenes readers, labels, scans and errors, so the fuzzer tests the code the trainer runs.

pub mod data;
