//! Dotted parameter paths, built part by part (as candle's `VarBuilder::pp`):
//! `ParamPath::root().pp("encoder").pp("s0").pp("proj")` is `encoder.s0.proj`, and
//! `.name("weight")` the full name of one of its tensors. The architecture builds each
//! layer's path once; the declaration, the device forward and the f64 reference all read
//! the names from it.

use std::fmt;

/// The dotted prefix of a layer's parameters (empty at the root).
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct ParamPath(String);

impl ParamPath {
    /// The empty path: `root().pp("a")` is `a`.
    pub fn root() -> ParamPath {
        ParamPath::default()
    }

    /// This path with `part` appended (`a.b` → `a.b.part`).
    pub fn pp(&self, part: impl fmt::Display) -> ParamPath {
        if self.0.is_empty() {
            ParamPath(part.to_string())
        } else {
            ParamPath(format!("{}.{part}", self.0))
        }
    }

    /// The full name of the tensor `leaf` under this path (`a.b` → `a.b.leaf`).
    pub fn name(&self, leaf: &str) -> String {
        self.pp(leaf).0
    }

    /// `{path}.weight`: a conv's or linear layer's weight, a group norm's γ.
    pub fn weight(&self) -> String {
        self.name("weight")
    }

    /// `{path}.bias`: a conv's or linear layer's bias, a group norm's β.
    pub fn bias(&self) -> String {
        self.name("bias")
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Whether the tensor `name` lies under this path (`a.b.weight` under `a.b`, not under `a.bc`).
    pub fn contains(&self, name: &str) -> bool {
        name.strip_prefix(self.0.as_str()).is_some_and(|rest| rest.is_empty() || rest.starts_with('.'))
    }
}

impl fmt::Display for ParamPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_join_their_parts_with_dots() {
        let block = ParamPath::root().pp("encoder").pp("s1").pp(format!("res{}", 2));
        assert_eq!(block.as_str(), "encoder.s1.res2");
        assert_eq!(block.pp("conv1").weight(), "encoder.s1.res2.conv1.weight");
        assert_eq!(block.pp("shortcut").pp("gn").bias(), "encoder.s1.res2.shortcut.gn.bias");
        assert!(block.contains("encoder.s1.res2.conv1.weight"));
        assert!(!ParamPath::root().pp("decoder.out.conv").contains("decoder.out.conv2.weight"));
    }
}
