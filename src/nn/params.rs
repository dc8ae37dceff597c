//! Parameters: named tensors. Names follow the module hierarchy with dots
//! (`encoder.s0.proj.conv1.weight`, built with [`super::ParamPath`]), the names
//! checkpoints use. The optimiser's state (Adam's moments) is the optimiser's
//! ([`super::optim::Moments`]), not the parameters'.

use crate::autograd::{Tape, Var};
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use crate::vk::Context;
use std::collections::HashMap;

pub struct Parameter {
    pub name: String,
    pub value: Tensor,
    /// Part of the L2 regulariser (conv and linear weights; not biases or GN parameters).
    pub regularised: bool,
}

#[derive(Default)]
pub struct Parameters {
    list: Vec<Parameter>,
}

impl Parameters {
    pub fn new() -> Parameters {
        Parameters::default()
    }

    /// Adds a parameter with initial values `init`.
    pub fn add(&mut self, ctx: &Context, name: &str, dims: &[usize], init: &[f32], regularised: bool) -> Result<&Parameter> {
        let valid = !name.is_empty() && name.split('.').all(|part| !part.is_empty() && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'));
        if !valid {
            return Err(Error::Internal(format!("parameter name {name:?}: expected dot-separated parts of letters, digits and _")));
        }
        if self.get(name).is_some() {
            return Err(Error::Internal(format!("parameter {name} is defined twice")));
        }
        self.list.push(Parameter { name: name.to_string(), value: ctx.tensor_from_f32(dims, init)?, regularised });
        Ok(&self.list[self.list.len() - 1])
    }

    pub fn get(&self, name: &str) -> Option<&Parameter> {
        self.list.iter().find(|p| p.name == name)
    }

    pub fn iter(&self) -> impl Iterator<Item = &Parameter> {
        self.list.iter()
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    /// Total number of values.
    pub fn count(&self) -> usize {
        self.list.iter().map(|p| p.value.numel()).sum()
    }

    /// One leaf variable per parameter on `tape`, requiring gradients, by name.
    pub fn vars(&self, tape: &mut Tape) -> ParamVars {
        ParamVars { by_name: self.list.iter().map(|p| (p.name.clone(), tape.leaf(p.value.clone(), true))).collect() }
    }
}

/// The parameters' variables on one tape, looked up by their dotted names: the
/// optimiser, checkpoints and the model find a parameter by name, never by position.
pub struct ParamVars {
    by_name: HashMap<String, Var>,
}

impl ParamVars {
    pub fn get(&self, name: &str) -> Option<&Var> {
        self.by_name.get(name)
    }

    pub fn len(&self) -> usize {
        self.by_name.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_name.is_empty()
    }
}

impl std::ops::Index<&str> for ParamVars {
    type Output = Var;

    /// The variable of parameter `name`; panics if there is none (use [`ParamVars::get`]
    /// where the name comes from outside).
    fn index(&self, name: &str) -> &Var {
        self.get(name).unwrap_or_else(|| panic!("no parameter named {name}"))
    }
}
