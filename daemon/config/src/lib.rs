//! ptbd-config: the one loader of ptbd's configurations, without Zenoh or an async runtime (so
//! the fuzz targets parse them as `ptbd` does).
//!
//! [`run`] is a test's configuration (`ptbd run`, a `load` of `ptbd serve`), [`serve`] a
//! service's (`ptbd serve`); both take the same `[bed]` ([`bed::BedSection`], one set of rules;
//! a service refuses the fields that describe a test's bed), the same `[zenoh]` section
//! ([`ptb_protocol::ZenohConfig`]), `[limits]` ([`ptbd_core::realtime::limits::Limits`]) and
//! `[integrity]` ([`integrity`]). [`catalog`] resolves schedule names and files, [`pretest`]
//! is the `[pretest]` section and the facts its checks look at, [`input_file`] reads the files
//! a configuration names (bounded, regular files only, confined to the lab's directories).
//! Every error names the field and the rule. What only Zenoh can check of a `[zenoh]` section
//! (its Zenoh file, its endpoints) is `ptb_zenoh::validate`, called by `ptbd`.

pub mod bed;
pub mod catalog;
pub mod input_file;
pub mod integrity;
pub mod pretest;
pub mod run;
pub mod serve;
