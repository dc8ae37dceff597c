//! The tape. An op on variables that require gradients records a node — its inputs and
//! a [`Backward`] holding what its backward needs. [`Tape::backward`] walks the nodes
//! in reverse order of recording (a reverse topological order, since a node's inputs
//! exist before it) and records each op's backward kernels into the same recorder as
//! the forward; the gradients of a variable used more than once are added up.
//!
//! An inference tape records nothing: no saved tensors, so intermediates return to the
//! pool as soon as their last handle is dropped. Each op's backward lives in the op's
//! own module, next to its forward (`ops::elu::elu`, `ops::binary::add`, ...).

use crate::error::{Error, Result};
use crate::ops;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;
use std::collections::HashMap;

/// A tensor on the tape. Cloning is cheap (the tensor is shared).
#[derive(Clone, Debug)]
pub struct Var {
    id: usize,
    value: Tensor,
    requires_grad: bool,
}

impl Var {
    pub fn value(&self) -> &Tensor {
        &self.value
    }

    pub fn requires_grad(&self) -> bool {
        self.requires_grad
    }
}

/// The backward of one recorded op: from the gradient of its output, the gradients of
/// its inputs, in the order they were recorded. `needs[i]` says whether input i
/// requires a gradient; return `None` for those that do not (and skip their kernels).
pub trait Backward {
    fn backward(&self, rec: &mut Recorder<'_>, grad_output: &Tensor, needs: &[bool]) -> Result<Vec<Option<Tensor>>>;
}

struct Node {
    inputs: Vec<usize>,
    needs: Vec<bool>,
    output: usize,
    backward: Box<dyn Backward>,
}

#[derive(Default)]
pub struct Tape {
    nodes: Vec<Node>,
    next_id: usize,
    inference: bool,
}

/// Gradients by variable, from [`Tape::backward`].
#[derive(Default)]
pub struct Gradients {
    by_id: HashMap<usize, Tensor>,
}

impl Gradients {
    pub fn get(&self, var: &Var) -> Option<&Tensor> {
        self.by_id.get(&var.id)
    }
}

impl Tape {
    /// A tape that records for backward.
    pub fn new() -> Tape {
        Tape::default()
    }

    /// A tape that records nothing (inference).
    pub fn inference() -> Tape {
        Tape { inference: true, ..Tape::default() }
    }

    pub fn is_inference(&self) -> bool {
        self.inference
    }

    /// Number of recorded nodes.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// A variable not produced by an op: an input or a parameter.
    pub fn leaf(&mut self, value: Tensor, requires_grad: bool) -> Var {
        self.next_id += 1;
        Var { id: self.next_id, value, requires_grad: requires_grad && !self.inference }
    }

    /// Records an op's output. `backward` is called only if the node is kept: on a
    /// recording tape, when some input requires gradients.
    pub fn record<B: Backward + 'static>(&mut self, inputs: &[&Var], output: Tensor, backward: impl FnOnce() -> B) -> Var {
        let requires_grad = !self.inference && inputs.iter().any(|v| v.requires_grad);
        self.next_id += 1;
        let var = Var { id: self.next_id, value: output, requires_grad };
        if requires_grad {
            self.nodes.push(Node {
                inputs: inputs.iter().map(|v| v.id).collect(),
                needs: inputs.iter().map(|v| v.requires_grad).collect(),
                output: var.id,
                backward: Box::new(backward()),
            });
        }
        var
    }

    /// Records the backward of every node that leads to `loss` (a one-element
    /// tensor), seeded with d loss = 1. Consumes the tape: the tensors its nodes saved
    /// are released once the gradients are recorded.
    pub fn backward(self, rec: &mut Recorder<'_>, loss: &Var) -> Result<Gradients> {
        if loss.value.numel() != 1 || loss.value.dtype() != DType::F32 {
            return Err(Error::Invalid(format!("backward: the loss must be one f32 value, got {:?}", loss.value)));
        }
        if !loss.requires_grad {
            return Err(Error::Invalid("backward: the loss does not depend on anything that requires gradients".into()));
        }
        let mut grads = Gradients::default();
        let seed = rec.tensor(loss.value.dims(), DType::F32)?;
        ops::fill::fill(rec, &seed, 1.0)?;
        grads.by_id.insert(loss.id, seed);
        for node in self.nodes.into_iter().rev() {
            // Nodes that do not lead to the loss have no output gradient.
            let Some(grad_output) = grads.by_id.get(&node.output).cloned() else { continue };
            let input_grads = node.backward.backward(rec, &grad_output, &node.needs)?;
            if input_grads.len() != node.inputs.len() {
                return Err(Error::Invalid(format!(
                    "backward: an op returned {} gradients for {} inputs",
                    input_grads.len(),
                    node.inputs.len()
                )));
            }
            for (input, grad) in node.inputs.into_iter().zip(input_grads) {
                let Some(grad) = grad else { continue };
                let total = match grads.by_id.remove(&input) {
                    // A new tensor: gradients may alias (add's backward passes its
                    // output gradient to both inputs), so never accumulate in place.
                    Some(existing) => ops::binary::add(rec, &existing, &grad)?,
                    None => grad,
                };
                grads.by_id.insert(input, total);
            }
        }
        Ok(grads)
    }
}
