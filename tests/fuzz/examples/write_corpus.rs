//! Writes every harness's seeds as the starting corpus of its cargo-fuzz target:
//! `cargo run --release -p invs-fuzz --example write_corpus -- fuzz/corpus`
//! (then `fuzz/corpus/<target>/seed_<i>`).

fn main() -> std::io::Result<()> {
    let root = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fuzz/corpus".into());
    for (name, _) in invs_fuzz::TARGETS {
        let dir = std::path::Path::new(&root).join(name);
        std::fs::create_dir_all(&dir)?;
        for (i, s) in invs_fuzz::seeds::seeds(name).iter().enumerate() {
            std::fs::write(dir.join(format!("seed_{i}")), s)?;
        }
    }
    Ok(())
}
