//! `ptbd vehicle`: the generic vehicle for a rated power.

use anyhow::Result;

/// Arguments of `ptbd vehicle`.
#[derive(clap::Args)]
pub struct Args {
    /// Rated power of the hybrid system, kW (20-1000).
    #[arg(long)]
    rated_power_kw: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let v = super::vehicle_for(args.rated_power_kw)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "generic vehicle for {} kW (gtr No. 4 Annex 10, eq. 1-6)",
        v.rated_power_kw
    );
    println!("  test mass                  {:>10.1} kg", v.test_mass_kg);
    println!("  curb mass                  {:>10.1} kg", v.curb_mass_kg);
    println!(
        "  frontal area               {:>10.3} m²",
        v.frontal_area_m2
    );
    println!("  drag coefficient           {:>10.4}", v.drag_coefficient);
    println!(
        "  rolling resistance coeff.  {:>10.5}",
        v.rolling_resistance_coefficient
    );
    println!(
        "  rotational mass factor     {:>10.2} (of curb mass)",
        v.rotational_mass_factor
    );
    Ok(())
}
