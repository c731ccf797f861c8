//! One integration-test binary (`autotests = false` in Cargo.toml), linked once: topical
//! modules below.

#[path = "integration/util.rs"]
mod util;

#[path = "integration/decompose_math.rs"]
mod decompose_math;

#[path = "integration/decompose_cli.rs"]
mod decompose_cli;

#[path = "integration/pipeline_cli.rs"]
mod pipeline_cli;

#[path = "integration/upres_cli.rs"]
mod upres_cli;

#[path = "integration/smoke_cli.rs"]
mod smoke_cli;

#[path = "integration/chunks_cli.rs"]
mod chunks_cli;
#[path = "integration/diff_cli.rs"]
mod diff_cli;
#[path = "integration/farm_slurm.rs"]
mod farm_slurm;
#[path = "integration/hardening_cli.rs"]
mod hardening_cli;
#[path = "integration/mutation.rs"]
mod mutation;
#[path = "integration/parsers.rs"]
mod parsers;
#[path = "integration/smoke_dictionary.rs"]
mod smoke_dictionary;
#[path = "integration/smoke_sim_cli.rs"]
mod smoke_sim_cli;
#[path = "integration/smoke_vdb.rs"]
mod smoke_vdb;
#[path = "integration/wrinkle_cli.rs"]
mod wrinkle_cli;
