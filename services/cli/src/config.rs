//! The one configuration file of a deployment (`--config <file>`, TOML; example:
//! `deploy/diverwatch.example.toml`). A `[node]` section says how every process joins the
//! network; one section per stage holds that stage's options and, in `[<stage>.node]`, node
//! options that differ for that stage (its metrics port, the router's listen endpoint). Flags
//! given on the command line override the file; the file overrides the built-in defaults.
//! Unknown keys are an error naming the key. Relative paths are relative to the working
//! directory, as on the command line.

use anyhow::{Context, Result, anyhow};
use diverwatch_core::evidence::EvidenceConfig;
use diverwatch_core::monitor::{DecisionRule, MonitorConfig};
use diverwatch_node::Mode;
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole file. Every section is optional.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// How every process of this deployment joins the network.
    #[serde(default)]
    pub node: NodeSection,
    #[serde(default)]
    pub router: RouterSection,
    #[serde(default)]
    pub source: SourceSection,
    #[serde(default)]
    pub imu: ImuSection,
    #[serde(default)]
    pub classify: ClassifySection,
    #[serde(default)]
    pub monitor: MonitorSection,
    #[serde(default)]
    pub recorder: RecorderSection,
    #[serde(default)]
    pub topside: TopsideSection,
}

/// Node options (`[node]`, and `[<stage>.node]` for one stage). Unset keys fall through to the
/// next level: flag, then `[<stage>.node]`, then `[node]`, then the Zenoh file, then defaults.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSection {
    /// `peer`, `client` or `router`.
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `["tcp/10.0.0.1:7447"]`.
    pub connect: Option<Vec<String>>,
    /// Endpoints to listen on.
    pub listen: Option<Vec<String>>,
    /// Robot the process reports for.
    pub robot: Option<String>,
    /// Address of the Prometheus `/metrics` endpoint, e.g. `"127.0.0.1:9464"`.
    pub metrics: Option<SocketAddr>,
    /// A Zenoh configuration file (JSON5) to start from, e.g. `deploy/zenoh/robot.json5`.
    pub zenoh_config: Option<PathBuf>,
}

impl NodeSection {
    /// `self` where set, else `base`.
    pub fn or(&self, base: &NodeSection) -> NodeSection {
        NodeSection {
            mode: self.mode.clone().or_else(|| base.mode.clone()),
            connect: self.connect.clone().or_else(|| base.connect.clone()),
            listen: self.listen.clone().or_else(|| base.listen.clone()),
            robot: self.robot.clone().or_else(|| base.robot.clone()),
            metrics: self.metrics.or(base.metrics),
            zenoh_config: self.zenoh_config.clone().or_else(|| base.zenoh_config.clone()),
        }
    }

    /// The mode, parsed.
    pub fn mode(&self) -> Result<Option<Mode>> {
        self.mode.as_deref().map(|m| m.parse::<Mode>().map_err(|e| anyhow!("mode: {e}"))).transpose()
    }
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouterSection {
    #[serde(default)]
    pub node: NodeSection,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSection {
    /// Recording to replay.
    pub recording: Option<PathBuf>,
    /// Replay speed factor.
    pub speed: Option<f64>,
    /// Replay as fast as possible.
    pub fast: Option<bool>,
    /// Re-key the recording under this robot name.
    pub as_robot: Option<String>,
    #[serde(default)]
    pub node: NodeSection,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuSection {
    /// `trans`, `rot` or `both`; must match the classifier's card.
    pub layout: Option<String>,
    /// Steps per window; must match the classifier's card.
    pub n: Option<usize>,
    #[serde(default)]
    pub node: NodeSection,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifySection {
    /// Model directory written by `diverwatch train`.
    pub model: Option<PathBuf>,
    #[serde(default)]
    pub node: NodeSection,
}

/// The monitor's rule and times; unset keys keep the paper's and our defaults (G = 15,
/// delta = 7, LOST after 1 s unseen, lost alert after 10 s).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorSection {
    /// Predictions kept by the consistency check (paper: G = 15).
    #[serde(rename = "G")]
    pub g: Option<usize>,
    /// Predictions on each side of a transition (paper: delta = 7).
    pub delta: Option<usize>,
    /// A diver unseen this long is LOST, s.
    pub lost_after_s: Option<f64>,
    /// A diver LOST this long (since last seen) raises an alert, s.
    pub lost_alert_after_s: Option<f64>,
    /// `paper` (the default: the consistency check of G and delta) or `evidence` (the CUSUM of
    /// the predictions' log-likelihood ratios; `replay --rule evidence`).
    pub rule: Option<String>,
    /// The evidence rule's false-alarm budget, alarms per diver-hour of swimming.
    pub false_alarms_per_hour: Option<f64>,
    /// The evidence rule's sampling interval, s.
    pub evidence_interval_s: Option<f64>,
    /// The evidence rule's clip of each sample's log-likelihood ratio, nats.
    pub evidence_llr_clip: Option<f64>,
    #[serde(default)]
    pub node: NodeSection,
}

impl MonitorSection {
    /// `base` with this section's keys applied, validated.
    pub fn apply(&self, base: MonitorConfig) -> Result<MonitorConfig> {
        let mut c = base;
        if let Some(g) = self.g {
            c.consistency.g = g;
        }
        if let Some(d) = self.delta {
            c.consistency.delta = d;
        }
        let ns = |key: &str, s: f64| -> Result<i64> {
            if s.is_finite() && s > 0.0 { Ok((s * 1e9).round() as i64) } else { Err(anyhow!("monitor.{key} must be a positive number of seconds, got {s}")) }
        };
        if let Some(s) = self.lost_after_s {
            c.lost_after_ns = ns("lost_after_s", s)?;
        }
        if let Some(s) = self.lost_alert_after_s {
            c.lost_alert_after_ns = ns("lost_alert_after_s", s)?;
        }
        let evidence_keys = [
            ("false_alarms_per_hour", self.false_alarms_per_hour),
            ("evidence_interval_s", self.evidence_interval_s),
            ("evidence_llr_clip", self.evidence_llr_clip),
        ];
        match self.rule.as_deref() {
            None | Some("paper") => {
                // An evidence setting under the paper's rule would be ignored without a word.
                if let Some((key, _)) = evidence_keys.iter().find(|(_, v)| v.is_some()) {
                    return Err(anyhow!("monitor.{key} is set, but it only applies with monitor.rule = \"evidence\""));
                }
            }
            Some("evidence") => {
                let d = EvidenceConfig::default();
                let e = crate::arg_groups::evidence_config(
                    self.false_alarms_per_hour.unwrap_or(diverwatch_core::evidence::DEFAULT_FALSE_ALARMS_PER_HOUR),
                    self.evidence_interval_s.unwrap_or(d.sample_interval_ns as f64 * 1e-9),
                    self.evidence_llr_clip.unwrap_or(d.llr_clip),
                    ["monitor.false_alarms_per_hour", "monitor.evidence_interval_s", "monitor.evidence_llr_clip"],
                )?;
                c.rule = DecisionRule::Evidence(e);
            }
            Some(other) => return Err(anyhow!("monitor.rule must be \"paper\" or \"evidence\", got {other:?}")),
        }
        c.validate().context("[monitor]")?;
        Ok(c)
    }
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderSection {
    /// MCAP file (or first file of a rotation) to write.
    pub out: Option<PathBuf>,
    /// Mark every channel synthetic.
    pub synthetic: Option<bool>,
    /// Start a new file when the current one reaches this many MiB.
    pub rotate_mb: Option<u64>,
    /// Start a new file after this many seconds.
    pub rotate_s: Option<f64>,
    #[serde(default)]
    pub node: NodeSection,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopsideSection {
    #[serde(default)]
    pub node: NodeSection,
}

impl Config {
    /// The parsed file, checked: modes parse, monitor values are valid.
    pub fn parse(text: &str) -> Result<Config> {
        let c: Config = toml::from_str(text)?;
        for (name, n) in c.node_sections() {
            n.mode().with_context(|| format!("[{name}]"))?;
            // The robot is a chunk of every key the process publishes (issue 14: `robot = ""`
            // was accepted).
            if let Some(r) = &n.robot
                && let Err(why) = check_robot_name(r)
            {
                return Err(anyhow!("[{name}] robot = {r:?}: {why}"));
            }
        }
        c.monitor.apply(MonitorConfig::default())?;
        if let Some(s) = c.source.speed
            && !(s.is_finite() && s > 0.0)
        {
            return Err(anyhow!("source.speed must be a positive number, got {s}"));
        }
        Ok(c)
    }

    fn node_sections(&self) -> [(&'static str, &NodeSection); 8] {
        [
            ("node", &self.node),
            ("router.node", &self.router.node),
            ("source.node", &self.source.node),
            ("imu.node", &self.imu.node),
            ("classify.node", &self.classify.node),
            ("monitor.node", &self.monitor.node),
            ("recorder.node", &self.recorder.node),
            ("topside.node", &self.topside.node),
        ]
    }

    /// The node options of one stage: its `[<stage>.node]` over `[node]`. Stage names are the
    /// heartbeat names (`features` is the `[imu]` section) or the section names.
    pub fn node_for(&self, stage: &str) -> NodeSection {
        let own = match stage {
            "router" => &self.router.node,
            "source" => &self.source.node,
            "imu" | "features" => &self.imu.node,
            "classify" => &self.classify.node,
            "monitor" => &self.monitor.node,
            "recorder" => &self.recorder.node,
            "topside" => &self.topside.node,
            _ => return self.node.clone(),
        };
        own.or(&self.node)
    }
}

/// Reads and checks a configuration file; errors name the file and the offending key.
pub fn load(path: &Path) -> Result<Config> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--config {}: cannot read", path.display()))?;
    Config::parse(&text).with_context(|| format!("--config {}", path.display()))
}

/// `load(path)` when a path is given, else the empty configuration (every key unset).
pub fn load_opt(path: Option<&Path>) -> Result<Config> {
    path.map_or_else(|| Ok(Config::default()), load)
}

/// Whether `robot` can name a robot: it is a chunk of every key the process publishes
/// (`diverwatch/<robot>/...`), so it must be non-empty, without spaces or a Zenoh wildcard or
/// separator. The file's `robot`, `--robot` and `source --as-robot` all go through this.
pub fn check_robot_name(robot: &str) -> std::result::Result<(), &'static str> {
    if robot.is_empty() || robot.chars().any(|ch| "/*$?#".contains(ch) || ch.is_whitespace()) {
        Err("a robot name must be non-empty, without spaces or any of / * $ ? #")
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_example_parses_and_layers_stage_nodes_over_the_node_section() {
        let text = include_str!("../../../deploy/diverwatch.example.toml");
        let c = Config::parse(text).unwrap();
        assert_eq!(c.node.mode().unwrap(), Some(Mode::Client));
        let classify = c.node_for("classify");
        assert_eq!(classify.connect, c.node.connect);
        assert_ne!(c.node_for("features").metrics, c.node_for("monitor").metrics, "each stage its own metrics port");
        assert_eq!(c.node_for("router").mode().unwrap(), Some(Mode::Router));
    }

    #[test]
    fn unknown_keys_are_errors_naming_the_key() {
        let e = format!("{:#}", Config::parse("[monitor]\nGG = 15\n").unwrap_err());
        assert!(e.contains("GG"), "{e}");
        let e = format!("{:#}", Config::parse("[nod]\nmode = \"peer\"\n").unwrap_err());
        assert!(e.contains("nod"), "{e}");
        let e = format!("{:#}", Config::parse("[imu.node]\nmetric = \"127.0.0.1:1\"\n").unwrap_err());
        assert!(e.contains("metric"), "{e}");
    }

    #[test]
    fn bad_values_are_errors_naming_what_was_wrong() {
        let e = format!("{:#}", Config::parse("[node]\nmode = \"broker\"\n").unwrap_err());
        assert!(e.contains("broker") && e.contains("[node]"), "{e}");
        let e = format!("{:#}", Config::parse("[monitor]\nG = 10\ndelta = 7\n").unwrap_err());
        assert!(e.contains("[monitor]"), "{e}");
        for (text, key) in [
            ("[node]\nrobot = \"\"\n", "[node] robot"),
            ("[imu.node]\nrobot = \"a/b\"\n", "[imu.node] robot"),
            ("[monitor.node]\nrobot = \"auv 1\"\n", "[monitor.node] robot"),
        ] {
            let e = format!("{:#}", Config::parse(text).unwrap_err());
            assert!(e.contains(key), "{e}");
        }
        let e = format!("{:#}", Config::parse("[monitor]\nG = 1000000\n").unwrap_err());
        assert!(e.contains("[monitor]") && e.contains("G = 1000000"), "{e}");
        let e = format!("{:#}", Config::parse("[monitor]\nlost_after_s = -1\n").unwrap_err());
        assert!(e.contains("lost_after_s"), "{e}");
        let e = format!("{:#}", Config::parse("[node]\nmetrics = \"not an address\"\n").unwrap_err());
        assert!(e.contains("metrics"), "{e}");
    }

    #[test]
    fn monitor_keys_apply_over_the_defaults() {
        let c = Config::parse("[monitor]\nG = 21\ndelta = 10\nlost_after_s = 2.5\n").unwrap();
        let m = c.monitor.apply(MonitorConfig::default()).unwrap();
        assert_eq!((m.consistency.g, m.consistency.delta, m.lost_after_ns), (21, 10, 2_500_000_000));
        assert_eq!(m.lost_alert_after_ns, MonitorConfig::default().lost_alert_after_ns);
        assert_eq!(m.rule, DecisionRule::Consistency);
    }

    #[test]
    fn the_evidence_rule_is_chosen_in_the_monitor_section() {
        let c = Config::parse("[monitor]\nrule = \"evidence\"\n").unwrap();
        let m = c.monitor.apply(MonitorConfig::default()).unwrap();
        assert_eq!(m.rule, DecisionRule::Evidence(EvidenceConfig::default()));
        let c = Config::parse("[monitor]\nrule = \"evidence\"\nfalse_alarms_per_hour = 0.001\nevidence_interval_s = 1.0\nevidence_llr_clip = 6.0\n").unwrap();
        let DecisionRule::Evidence(e) = c.monitor.apply(MonitorConfig::default()).unwrap().rule else { panic!("not the evidence rule") };
        let want = EvidenceConfig::for_budget(0.001, 1_000_000_000).unwrap().with_llr_clip(6.0).unwrap();
        assert_eq!(e, want);
        assert_eq!(Config::parse("[monitor]\nrule = \"paper\"\n").unwrap().monitor.apply(MonitorConfig::default()).unwrap().rule, DecisionRule::Consistency);
        // Each bad value is an error naming its key.
        for (text, key) in [
            ("rule = \"cusum\"", "monitor.rule"),
            ("false_alarms_per_hour = 0.01", "monitor.false_alarms_per_hour"),
            ("rule = \"paper\"\nevidence_llr_clip = 6.0", "monitor.evidence_llr_clip"),
            ("rule = \"evidence\"\nfalse_alarms_per_hour = -1.0", "monitor.false_alarms_per_hour"),
            ("rule = \"evidence\"\nevidence_interval_s = 0.0", "monitor.evidence_interval_s"),
            ("rule = \"evidence\"\nevidence_llr_clip = inf", "monitor.evidence_llr_clip"),
        ] {
            let e = format!("{:#}", Config::parse(&format!("[monitor]\n{text}\n")).unwrap_err());
            assert!(e.contains(key), "{text}: {e}");
        }
    }
}
