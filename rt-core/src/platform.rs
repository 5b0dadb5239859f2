//! What the machine must offer for these binaries to run.

/// Refuses to run on a CPU without the instructions the build assumes (`.cargo/config.toml` targets x86-64-v3),
/// with a message instead of an illegal-instruction crash somewhere in the first cycle.
pub fn check_cpu() -> Result<(), String> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut missing = Vec::new();
        if cfg!(target_feature = "avx2") && !std::arch::is_x86_feature_detected!("avx2") {
            missing.push("AVX2");
        }
        if cfg!(target_feature = "fma") && !std::arch::is_x86_feature_detected!("fma") {
            missing.push("FMA");
        }
        if !missing.is_empty() {
            return Err(format!(
                "this CPU lacks {}, which this build requires (x86-64-v3); rebuild without the target-cpu setting \
                 in .cargo/config.toml",
                missing.join(" and ")
            ));
        }
    }
    Ok(())
}
