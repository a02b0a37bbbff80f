//! `galfenol model`: the Fig. 6 analogue, twin against the nominal model with and without
//! amplifier dynamics, at 1 Hz and 100 Hz.

use crate::cli::ModelArgs;
use crate::exit::BadInput;
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use galfenol_experiment::model_fit::{ModelFit, Protocol, model_fit};
use std::path::{Path, PathBuf};

/// DESIGN §7 reference values (µm): (with amplifier dynamics, without).
fn design_values(frequency_hz: f64) -> Option<(f64, f64)> {
    match frequency_hz as u32 {
        1 => Some((0.096, 0.097)),
        100 => Some((0.024, 0.303)),
        _ => None,
    }
}

pub fn run(args: ModelArgs) -> anyhow::Result<()> {
    let config = super::load_config_with_model(&args.config.path, args.model.as_deref())?;
    if !(args.amplitude_v.is_finite() && args.amplitude_v > 0.0) {
        return Err(BadInput(format!("--amplitude-v must be a positive number of volts, got {}", args.amplitude_v)).into());
    }
    let twin_name = args.twin.clone().unwrap_or_else(|| config.scenarios[0].twin_name.clone());
    let twin = config.twins.get(&twin_name).cloned().ok_or_else(|| {
        BadInput(format!(
            "--twin: {} has no [twin.{twin_name}] (it has: {})",
            args.config.path.display(),
            config.twins.keys().cloned().collect::<Vec<_>>().join(", ")
        ))
    })?;
    let out_dir = args.out.unwrap_or_else(|| PathBuf::from("out").join(&config.family));
    super::prepare_out_dir(&out_dir)?;

    let mut table = Table::new();
    table.load_preset(UTF8_FULL_CONDENSED);
    table.set_header(["sine", "max |x_twin − x_model| µm, with amplifier", "without amplifier", "DESIGN §7 (with / without)"]);
    for frequency_hz in [1.0, 100.0] {
        let protocol = Protocol::for_frequency(&config.scenarios, frequency_hz);
        let fit = model_fit(&config.controller.model, &twin, protocol, args.amplitude_v)?;
        let file = out_dir.join(format!("model-{}hz.csv", frequency_hz as u32));
        write(&file, &fit)?;
        let design =
            design_values(frequency_hz).filter(|_| args.amplitude_v == 10.0).map_or("—".into(), |(a, b)| format!("{a:.3} / {b:.3}"));
        table.add_row([
            format!("{} V, {} Hz, window [{}, {}] s", args.amplitude_v, frequency_hz, protocol.window_s[0], protocol.window_s[1]),
            format!("{:.4}", fit.with_amplifier_um),
            format!("{:.4}", fit.without_amplifier_um),
            design,
        ]);
    }
    match &args.model {
        Some(m) => println!("twin \"{twin_name}\" against the model of {} (DESIGN §7's values are for the configured model):", m.display()),
        None => println!("twin \"{twin_name}\" against the nominal model of {}:", args.config.path.display()),
    }
    println!("{table}");
    println!("wrote model-1hz.csv and model-100hz.csv to {}", out_dir.display());
    Ok(())
}

fn write(path: &Path, fit: &ModelFit) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    w.write_record(["t_s", "u_v", "x_twin_m", "x_model_m", "x_model_static_m"])?;
    for r in &fit.rows {
        w.write_record([
            r.t_s.to_string(),
            r.command_v.to_string(),
            r.twin_m.to_string(),
            r.model_m.to_string(),
            r.model_static_m.to_string(),
        ])?;
    }
    w.flush()?;
    Ok(())
}
