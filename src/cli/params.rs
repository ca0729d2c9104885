//! Solver parameters on the command line, by the field names of `SolverParams` (the
//! service's `params`): a JSON file, then `--set NAME=VALUE` over it. Nothing here lists
//! the parameters: serde reads them, so the command line cannot drift from the solver.

use std::path::PathBuf;

use anyhow::Context;
use rigidity::solver::SolverParams;

/// Solver parameters: defaults, then `--params`, then each `--set`.
#[derive(clap::Args, Debug, Default)]
pub struct ParamArgs {
    /// Solver parameters as a JSON file: an object with the service's `params` fields.
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// One solver parameter, over `--params`; repeatable. The value is JSON, or else
    /// text: `--set clusters=3`, `--set clusters=auto`, `--set surface_spacing=0`.
    /// `rigidity params` prints every parameter with its default.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
}

impl ParamArgs {
    /// The parameters: `base` (a caller's own defaults over the solver's), then the file,
    /// then the `--set`s. An unknown name or a bad value is an error that names it.
    pub fn resolve(
        &self,
        base: serde_json::Map<String, serde_json::Value>,
    ) -> anyhow::Result<SolverParams> {
        let mut object = base;
        if let Some(path) = &self.params {
            let file: serde_json::Value = super::read_json(path)?;
            let serde_json::Value::Object(file) = file else {
                anyhow::bail!("{}: the parameters must be a JSON object", path.display());
            };
            object.extend(file);
        }
        for item in &self.set {
            let (name, value) = item
                .split_once('=')
                .with_context(|| format!("--set {item}: expected NAME=VALUE"))?;
            let value = serde_json::from_str(value)
                .unwrap_or_else(|_| serde_json::Value::String(value.to_owned()));
            object.insert(name.trim().to_owned(), value);
        }
        let value = serde_json::Value::Object(object);
        serde_path_to_error::deserialize(value)
            .map_err(|e| anyhow::anyhow!("solver parameter `{}`: {}", e.path(), e.inner()))
    }
}

/// `rigidity params`: every solver parameter with its default, as JSON.
pub fn print_defaults() -> anyhow::Result<()> {
    println!(
        "{}",
        serde_json::to_string_pretty(&SolverParams::default())?
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rigidity::solver::Clusters;

    fn args(set: &[&str]) -> ParamArgs {
        ParamArgs {
            params: None,
            set: set.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn set_reads_json_or_text_by_the_solver_s_names() {
        let p = args(&[
            "clusters=3",
            "window=4",
            "surface_spacing=0",
            "search=dense",
        ])
        .resolve(Default::default())
        .unwrap();
        assert_eq!(p.clusters, Clusters::Count(3));
        assert_eq!((p.window, p.surface_spacing), (4, 0.0));
        let p = args(&["clusters=auto"])
            .resolve(
                serde_json::json!({"clusters": 3})
                    .as_object()
                    .unwrap()
                    .clone(),
            )
            .unwrap();
        assert_eq!(p.clusters, Clusters::Auto);
    }

    #[test]
    fn a_bad_name_or_value_is_named() {
        let err = args(&["windw=3"]).resolve(Default::default()).unwrap_err();
        assert!(err.to_string().contains("windw"), "{err}");
        let err = args(&["window=-1"])
            .resolve(Default::default())
            .unwrap_err();
        assert!(err.to_string().contains("window"), "{err}");
        let err = args(&["window"]).resolve(Default::default()).unwrap_err();
        assert!(err.to_string().contains("NAME=VALUE"), "{err}");
    }
}
