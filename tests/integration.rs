//! One integration-test binary (see STYLE.md): topical modules below.

#[path = "integration/util.rs"]
mod util;

#[path = "integration/decompose_math.rs"]
mod decompose_math;
