//! The network's architecture as data (MODEL.md's tables): blocks with their dotted
//! names and channels, the aggregated scales, and every parameter's name, shape and
//! initialisation. The device model ([`super::network`]) and the f64 reference
//! ([`super::reference`]) are both built from this one description, so the names and
//! shapes cannot drift apart.

use super::config::{ModelConfig, Preset};
use crate::nn::ParamPath;

/// Input channels per view: d_lq, r, g, b, nx, ny, nz, area.
pub const INPUT_CHANNELS: usize = 8;
/// Hidden width of the attention scorer, and the width of P_in / W (32×36), in every preset.
pub const AGGREGATION_WIDTH: usize = 32;
/// Channels of the homogeneous point x_n.
pub const POINT_CHANNELS: usize = 4;
/// Inputs of the transform's MLP: the 12 free entries of T_{t,n} (rotation row-major,
/// then translation).
pub const POSE_ENTRIES: usize = 12;
/// Hidden width of the MLP.
pub const MLP_WIDTH: usize = 128;
/// Layers of the MLP (12→128→128→128→1152).
pub const MLP_LAYERS: usize = 4;
/// The side every image side must be a multiple of (four stride-2 stages).
pub const SIZE_MULTIPLE: usize = 16;

/// One block of MODEL.md's "Blocks".
#[derive(Clone, Debug, PartialEq)]
pub enum BlockKind {
    /// `Projection(k, s, ci→co)`.
    Projection { kernel: usize, stride: usize },
    /// `Residual(c)`: `cin == cout`.
    Residual,
    /// `UpProjection(ci→co)`: output at twice the size.
    UpProjection,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Block {
    /// Dotted prefix of its parameters, e.g. `encoder.s1.res2`.
    pub path: ParamPath,
    pub kind: BlockKind,
    pub cin: usize,
    pub cout: usize,
    /// Group norm groups of its norms (all on `cout` channels).
    pub groups: usize,
}

/// One encoder stage (S0..S3, E): its blocks and output channels; its output is
/// aggregated across views at stride `2^scale`.
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    /// `s0`, `s1`, `s2`, `s3`, `e`.
    pub name: &'static str,
    pub scale: u32,
    pub channels: usize,
    pub blocks: Vec<Block>,
}

/// One decoder step: `concat(UpProjection(previous), aggregated encoder stage skip)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Up {
    pub block: Block,
    /// Index into [`Architecture::stages`] of the concatenated skip.
    pub skip: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Architecture {
    pub preset: Preset,
    pub stages: Vec<Stage>,
    pub ups: Vec<Up>,
    /// `decoder.out.res1`, `decoder.out.res2`.
    pub out_blocks: Vec<Block>,
    /// Channels into the final conv3x3 (→ 1, with bias), named `decoder.out.conv`.
    pub out_channels: usize,
}

/// The paths of one block's convs and norms: every name of a block is made here, and
/// the declaration ([`Module`]), the device forward ([`super::blocks`]) and the f64
/// reference read it. The shortcut's exist in Projection and UpProjection blocks only.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockParams {
    pub conv1: ParamPath,
    pub gn1: ParamPath,
    pub conv2: ParamPath,
    pub gn2: ParamPath,
    pub shortcut_conv: ParamPath,
    pub shortcut_gn: ParamPath,
}

impl Block {
    pub fn params(&self) -> BlockParams {
        let p = &self.path;
        BlockParams { conv1: p.pp("conv1"), gn1: p.pp("gn1"), conv2: p.pp("conv2"), gn2: p.pp("gn2"), shortcut_conv: p.pp("shortcut").pp("conv"), shortcut_gn: p.pp("shortcut").pp("gn") }
    }
}

/// The attention scorer's three convs at a stage: `aggregation.{s}.scorer.conv{1,2,3}`.
#[derive(Clone, Debug, PartialEq)]
pub struct ScorerParams {
    pub conv1: ParamPath,
    pub conv2: ParamPath,
    pub conv3: ParamPath,
}

pub fn scorer(stage: &str) -> ScorerParams {
    let p = ParamPath::root().pp("aggregation").pp(stage).pp("scorer");
    ScorerParams { conv1: p.pp("conv1"), conv2: p.pp("conv2"), conv3: p.pp("conv3") }
}

/// The feature transform's 1×1 convs at a stage: `transform.{s}.p_in`, `transform.{s}.p_out`.
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectionParams {
    pub p_in: ParamPath,
    pub p_out: ParamPath,
}

pub fn projection(stage: &str) -> ProjectionParams {
    let p = ParamPath::root().pp("transform").pp(stage);
    ProjectionParams { p_in: p.pp("p_in"), p_out: p.pp("p_out") }
}

/// `transform.mlp.{i}` for layer i in 0..4.
pub fn mlp_layer(layer: usize) -> ParamPath {
    ParamPath::root().pp("transform").pp("mlp").pp(layer)
}

/// The final conv3x3 (→ Δ̂, with bias): `decoder.out.conv`.
pub fn output_conv() -> ParamPath {
    ParamPath::root().pp("decoder").pp("out").pp("conv")
}

/// Group norm groups for `channels` at `preset`: 8, or min(8, C/2) in `tiny`.
pub fn gn_groups(preset: Preset, channels: usize) -> usize {
    match preset {
        Preset::Tiny => 8.min(channels / 2).max(1),
        Preset::Paper | Preset::Small => 8,
    }
}

impl Architecture {
    pub fn new(preset: Preset) -> Architecture {
        let c = |width: usize| width / preset.width_divisor();
        let block = |path: ParamPath, kind: BlockKind, cin: usize, cout: usize| Block { path, kind, cin, cout, groups: gn_groups(preset, cout) };
        let (encoder, decoder) = (ParamPath::root().pp("encoder"), ParamPath::root().pp("decoder"));
        let mut stages = Vec::new();
        let mut cin = INPUT_CHANNELS;
        let table = [("s0", 7, 1, c(16), 1), ("s1", 3, 2, c(32), 2), ("s2", 3, 2, c(64), 2), ("s3", 3, 2, c(128), 2), ("e", 3, 2, c(256), 5)];
        for (scale, (name, kernel, stride, cout, residuals)) in table.into_iter().enumerate() {
            let stage = encoder.pp(name);
            let mut blocks = vec![block(stage.pp("proj"), BlockKind::Projection { kernel, stride }, cin, cout)];
            for r in 1..=residuals {
                blocks.push(block(stage.pp(format!("res{r}")), BlockKind::Residual, cout, cout));
            }
            stages.push(Stage { name, scale: scale as u32, channels: cout, blocks });
            cin = cout;
        }
        let mut ups = Vec::new();
        for (name, cout, skip) in [("u3", c(256), 3), ("u2", c(128), 2), ("u1", c(64), 1), ("u0", c(32), 0)] {
            ups.push(Up { block: block(decoder.pp(name).pp("up"), BlockKind::UpProjection, cin, cout), skip });
            cin = cout + stages[skip].channels;
        }
        let out_blocks = (1..=2).map(|r| block(decoder.pp("out").pp(format!("res{r}")), BlockKind::Residual, cin, cin)).collect();
        Architecture { preset, stages, ups, out_blocks, out_channels: cin }
    }
}

/// How a parameter is initialised (PyTorch's defaults, MODEL.md's MLP exception).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Conv and linear weights: Kaiming-uniform with a = √5, i.e. U(±1/√fan_in).
    KaimingUniform { fan_in: usize },
    /// Conv and linear biases: U(±1/√fan_in).
    Bias { fan_in: usize },
    /// Group norm γ.
    Ones,
    /// Group norm β.
    Zeros,
    /// The MLP's last weight: Kaiming-uniform × 0.01.
    ScaledKaimingUniform { fan_in: usize, scale: f32 },
    /// The MLP's last bias: `[I_32 | 0]` (32×36 row-major), so W starts as the identity
    /// on the projected features.
    IdentityFilter,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ParamSpec {
    pub name: String,
    pub dims: Vec<usize>,
    pub init: Init,
    /// In the L2 regulariser (conv and linear weights only).
    pub regularised: bool,
}

/// Something with parameters: it declares each one (dotted name, shape,
/// initialisation) to a visitor. Everything that handles parameters — initialisation,
/// checkpoints, the optimiser, the C ABI — finds them by these names, never by
/// position.
pub trait Module {
    fn visit(&self, out: &mut Declare<'_>);
}

/// The visitor of [`Module::visit`], with the declarations the network's layers make.
pub struct Declare<'a>(&'a mut dyn FnMut(ParamSpec));

impl Declare<'_> {
    fn push(&mut self, name: String, dims: Vec<usize>, init: Init, regularised: bool) {
        (self.0)(ParamSpec { name, dims, init, regularised });
    }

    /// `{path}.weight` [co, ci, k, k] and, if `bias`, `{path}.bias` [co].
    pub fn conv(&mut self, path: &ParamPath, ci: usize, co: usize, k: usize, bias: bool) {
        let fan_in = ci * k * k;
        self.push(path.weight(), vec![co, ci, k, k], Init::KaimingUniform { fan_in }, true);
        if bias {
            self.push(path.bias(), vec![co], Init::Bias { fan_in }, false);
        }
    }

    /// Group norm γ (`{path}.weight`) and β (`{path}.bias`) of `c` channels.
    pub fn norm(&mut self, path: &ParamPath, c: usize) {
        self.push(path.weight(), vec![c], Init::Ones, false);
        self.push(path.bias(), vec![c], Init::Zeros, false);
    }

    /// A linear layer `{path}.weight` [out, in], `{path}.bias` [out].
    pub fn linear(&mut self, path: &ParamPath, fan_in: usize, out: usize, weight: Init, bias: Init) {
        self.push(path.weight(), vec![out, fan_in], weight, true);
        self.push(path.bias(), vec![out], bias, false);
    }
}

impl Module for Block {
    fn visit(&self, d: &mut Declare<'_>) {
        let p = self.params();
        // The first conv: k×k (Projection), 3×3 to 4·C_out (UpProjection), 3×3 (Residual).
        let (k1, c1) = match self.kind {
            BlockKind::Residual => (3, self.cout),
            BlockKind::Projection { kernel, .. } => (kernel, self.cout),
            BlockKind::UpProjection => (3, 4 * self.cout),
        };
        d.conv(&p.conv1, self.cin, c1, k1, false);
        d.norm(&p.gn1, self.cout);
        d.conv(&p.conv2, self.cout, self.cout, 3, false);
        d.norm(&p.gn2, self.cout);
        if self.kind != BlockKind::Residual {
            d.conv(&p.shortcut_conv, self.cin, c1, 1, false);
            d.norm(&p.shortcut_gn, self.cout);
        }
    }
}

/// The whole model of a config: the architecture's blocks and output conv, the
/// attention scorers, the feature transform.
impl Module for ModelConfig {
    fn visit(&self, d: &mut Declare<'_>) {
        let arch = Architecture::new(self.preset);
        let blocks = arch.stages.iter().flat_map(|s| &s.blocks).chain(arch.ups.iter().map(|u| &u.block)).chain(&arch.out_blocks);
        for b in blocks {
            b.visit(d);
        }
        d.conv(&output_conv(), arch.out_channels, 1, 3, true);
        let a = AGGREGATION_WIDTH;
        if self.aggregation == super::config::Aggregation::Attention {
            for stage in &arch.stages {
                let p = scorer(stage.name);
                d.conv(&p.conv1, 2 * stage.channels, a, 3, true);
                d.conv(&p.conv2, a, a, 1, true);
                d.conv(&p.conv3, a, 1, 1, true);
            }
        }
        if self.has_transform() {
            let widths = mlp_widths();
            for layer in 0..MLP_LAYERS {
                let (fan_in, out) = (widths[layer], widths[layer + 1]);
                if layer + 1 == MLP_LAYERS {
                    d.linear(&mlp_layer(layer), fan_in, out, Init::ScaledKaimingUniform { fan_in, scale: 0.01 }, Init::IdentityFilter);
                } else {
                    d.linear(&mlp_layer(layer), fan_in, out, Init::KaimingUniform { fan_in }, Init::Bias { fan_in });
                }
            }
            for stage in &arch.stages {
                let p = projection(stage.name);
                d.conv(&p.p_in, stage.channels, a, 1, true);
                d.conv(&p.p_out, a, stage.channels, 1, true);
            }
        }
    }
}

/// Widths of the MLP's layers: 12, 128, 128, 128, 1152 (= 32·36).
pub fn mlp_widths() -> [usize; MLP_LAYERS + 1] {
    [POSE_ENTRIES, MLP_WIDTH, MLP_WIDTH, MLP_WIDTH, AGGREGATION_WIDTH * (AGGREGATION_WIDTH + POINT_CHANNELS)]
}

/// Every parameter of `config`'s model, in a fixed order (the order initialisation
/// draws its random numbers in).
pub fn parameters(config: &ModelConfig) -> Vec<ParamSpec> {
    let mut out = Vec::new();
    config.visit(&mut Declare(&mut |spec| out.push(spec)));
    out
}

/// The markdown table of every parameter of the full model (attention with the
/// feature transform) and its shape in each preset, as docs/model.md lists them.
pub fn parameter_table() -> String {
    use super::config::{Aggregation, Transform};
    let specs: Vec<Vec<ParamSpec>> = Preset::ALL.iter().map(|&p| parameters(&ModelConfig::new(p, Aggregation::Attention, Transform::Fused))).collect();
    let mut out = String::from("| name | paper | small | tiny | L2 |\n|---|---|---|---|---|\n");
    for (i, spec) in specs[0].iter().enumerate() {
        let shapes: Vec<String> = specs.iter().map(|s| format!("{:?}", s[i].dims)).collect();
        out += &format!("| `{}` | {} | {} | {} | {} |\n", spec.name, shapes[0], shapes[1], shapes[2], if spec.regularised { "yes" } else { "" });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{Aggregation, Transform};

    #[test]
    fn the_paper_preset_has_the_papers_shapes() {
        let arch = Architecture::new(Preset::Paper);
        let channels: Vec<usize> = arch.stages.iter().map(|s| s.channels).collect();
        assert_eq!(channels, [16, 32, 64, 128, 256]);
        assert_eq!(arch.out_channels, 48);
        let ups: Vec<(usize, usize)> = arch.ups.iter().map(|u| (u.block.cin, u.block.cout)).collect();
        assert_eq!(ups, [(256, 256), (384, 128), (192, 64), (96, 32)]);
        // MODEL.md: about 14.0 M parameters (the baseline network).
        let count: usize = parameters(&ModelConfig::new(Preset::Paper, Aggregation::None, Transform::Off)).iter().map(|p| p.dims.iter().product::<usize>()).sum();
        assert!((13_500_000..14_500_000).contains(&count), "{count} parameters");
    }

    #[test]
    fn docs_model_md_lists_every_parameter_with_its_shape() {
        let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/model.md")).unwrap();
        let (begin, end) = ("<!-- parameters: begin -->\n", "<!-- parameters: end -->");
        let listed = doc.split(begin).nth(1).and_then(|rest| rest.split(end).next()).unwrap_or("");
        let want = parameter_table();
        assert!(listed == want, "docs/model.md's parameter table is out of date; between the markers it should read:\n{want}");
    }

    #[test]
    fn names_are_unique_and_tiny_groups_divide_channels() {
        for preset in Preset::ALL {
            let config = ModelConfig::new(preset, Aggregation::Attention, Transform::Literal);
            let specs = parameters(&config);
            let names: std::collections::HashSet<&str> = specs.iter().map(|p| p.name.as_str()).collect();
            assert_eq!(names.len(), specs.len());
            let arch = Architecture::new(preset);
            for b in arch.stages.iter().flat_map(|s| &s.blocks).chain(arch.ups.iter().map(|u| &u.block)).chain(&arch.out_blocks) {
                assert_eq!(b.cout % b.groups, 0, "{} of {preset}", b.path);
            }
        }
    }
}
