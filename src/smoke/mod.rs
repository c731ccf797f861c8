//! `iterfx smoke`: model-reduced smoke with local divergence-free bases, thesis chapter 3
//! (issue 4). Nothing landed yet.
