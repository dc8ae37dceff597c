//! What a model is: its preset (sizes), how the views of a location are aggregated,
//! and whether the warped features pass through the feature transform. Kept in every
//! checkpoint's metadata, so that a checkpoint alone rebuilds its model.

use crate::error::{Error, Result};
use crate::files::excerpt;

/// The network's sizes (MODEL.md): `paper` (96×288), `small` (every width halved,
/// 48×144), `tiny` (every width quartered, 48×144).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    Paper,
    Small,
    Tiny,
}

impl Preset {
    pub const ALL: [Preset; 3] = [Preset::Paper, Preset::Small, Preset::Tiny];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Small => "small",
            Preset::Tiny => "tiny",
        }
    }

    /// What the paper's widths (16..256) are divided by.
    pub fn width_divisor(self) -> usize {
        match self {
            Preset::Paper => 1,
            Preset::Small => 2,
            Preset::Tiny => 4,
        }
    }

    /// Input height × width.
    pub fn image_size(self) -> (usize, usize) {
        match self {
            Preset::Paper => (96, 288),
            Preset::Small | Preset::Tiny => (48, 144),
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = Error;

    fn from_str(s: &str) -> Result<Preset> {
        Preset::ALL.into_iter().find(|p| p.name() == s.trim()).ok_or_else(|| Error::InvalidArgument(format!("unknown preset {} (known: paper, small, tiny)", excerpt(s))))
    }
}

/// How the views of one location are combined (MODEL.md, "Aggregation").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aggregation {
    /// Every view on its own: the single-view baseline.
    None,
    Average,
    Attention,
}

/// The feature transform of the warped maps (MODEL.md, "Feature transform").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transform {
    Off,
    /// As written: P_in, the dynamic 1×1 filter W_{t,n} on [P_in(F); x_n], P_out.
    Literal,
    /// The same function of the same parameters through composed matrices.
    Fused,
}

macro_rules! named_enum {
    ($ty:ident, $what:literal, $($variant:ident => $name:literal),+) => {
        impl $ty {
            pub const ALL: &'static [$ty] = &[$($ty::$variant),+];
            pub fn name(self) -> &'static str {
                match self { $($ty::$variant => $name),+ }
            }
        }
        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
        impl std::str::FromStr for $ty {
            type Err = Error;
            fn from_str(s: &str) -> Result<$ty> {
                $ty::ALL.iter().copied().find(|v| v.name() == s.trim()).ok_or_else(|| {
                    let known: Vec<&str> = $ty::ALL.iter().map(|v| v.name()).collect();
                    Error::InvalidArgument(format!(concat!("unknown ", $what, " {} (known: {})"), $crate::files::excerpt(s), known.join(", ")))
                })
            }
        }
    };
}

named_enum!(Aggregation, "aggregation", None => "none", Average => "average", Attention => "attention");
named_enum!(Transform, "transform", Off => "off", Literal => "literal", Fused => "fused");

/// A model: preset, aggregation and transform. `transform` only matters where the
/// views are aggregated; `Fused` and `Literal` have the same parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ModelConfig {
    pub preset: Preset,
    pub aggregation: Aggregation,
    pub transform: Transform,
}

impl ModelConfig {
    pub fn new(preset: Preset, aggregation: Aggregation, transform: Transform) -> ModelConfig {
        ModelConfig { preset, aggregation, transform }
    }

    /// Whether the model has the feature transform's parameters (the MLP, P_in, P_out).
    pub fn has_transform(&self) -> bool {
        self.aggregation != Aggregation::None && self.transform != Transform::Off
    }

    /// The same model evaluated another way (literal ↔ fused): same parameters.
    pub fn with_transform(self, transform: Transform) -> Result<ModelConfig> {
        let same_parameters = (self.transform == Transform::Off) == (transform == Transform::Off) || self.aggregation == Aggregation::None;
        if !same_parameters {
            return Err(Error::InvalidArgument(format!("--transform {transform}: the weights were made with transform {}, which has other parameters", self.transform)));
        }
        Ok(ModelConfig { transform, ..self })
    }

    /// As stored in a checkpoint's metadata (`config.model`).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({ "preset": self.preset.name(), "aggregation": self.aggregation.name(), "transform": self.transform.name() })
    }

    /// From the metadata of the checkpoint at `path` (named in errors).
    pub fn from_json(value: &serde_json::Value, path: &std::path::Path) -> Result<ModelConfig> {
        let field = |name: &str| -> Result<&str> {
            value.get(name).and_then(|v| v.as_str()).ok_or_else(|| Error::file_field(path, format!("config.model.{name}"), "missing from the metadata, or not a string"))
        };
        let wrap = |e: Error| Error::file_field(path, "config.model", e);
        Ok(ModelConfig {
            preset: field("preset")?.parse().map_err(wrap)?,
            aggregation: field("aggregation")?.parse().map_err(wrap)?,
            transform: field("transform")?.parse().map_err(wrap)?,
        })
    }
}

impl std::fmt::Display for ModelConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} preset, {} aggregation, transform {}", self.preset, self.aggregation, self.transform)
    }
}
