//! The tape. An op on variables that require gradients records a node — its inputs and
//! a [`Backward`] holding what its backward needs. [`Tape::backward`] walks the nodes
//! in reverse order of recording (a reverse topological order, since a node's inputs
//! exist before it) and records each op's backward kernels into the same recorder as
//! the forward; the gradients of a variable used more than once are added up. A node
//! may have several outputs ([`Tape::record_many`], e.g. a split): its backward gets
//! the gradients of those that lead to the loss.
//!
//! Variable ids are unique across all tapes, and [`Gradients`] know their tape, so a
//! variable of another tape never finds a gradient that is not its own.
//!
//! An inference tape records nothing: no saved tensors, so intermediates return to the
//! pool as soon as their last handle is dropped. Each op's backward lives in the op's
//! own module, next to its forward (`ops::elu::elu`, `ops::binary::add`, ...).

use crate::error::{mismatch, Error, Result, Value};
use crate::ops;
use crate::tensor::{DType, Tensor};
use crate::vk::Recorder;
use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Ids of variables and of tapes, from process-wide counters: unique across tapes.
static NEXT_VAR: AtomicUsize = AtomicUsize::new(0);
static NEXT_TAPE: AtomicUsize = AtomicUsize::new(0);

fn fresh(counter: &AtomicUsize) -> usize {
    counter.fetch_add(1, Ordering::Relaxed)
}

/// A tensor on the tape. Cloning is cheap (the tensor is shared).
#[derive(Clone, Debug)]
pub struct Var {
    id: usize,
    /// The tape that made it.
    tape: usize,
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

/// The backward of an op with several outputs: `grad_outputs[k]` is the gradient of
/// output k, `None` where that output does not lead to the loss (at least one does).
pub trait BackwardMany {
    fn backward(&self, rec: &mut Recorder<'_>, grad_outputs: &[Option<Tensor>], needs: &[bool]) -> Result<Vec<Option<Tensor>>>;
}

enum Rule {
    One(Box<dyn Backward>),
    Many(Box<dyn BackwardMany>),
}

struct Node {
    inputs: Vec<usize>,
    needs: Vec<bool>,
    outputs: Vec<usize>,
    rule: Rule,
}

pub struct Tape {
    id: usize,
    nodes: Vec<Node>,
    inference: bool,
}

impl Default for Tape {
    /// A recording tape, as [`Tape::new`].
    fn default() -> Tape {
        Tape { id: fresh(&NEXT_TAPE), nodes: Vec::new(), inference: false }
    }
}

/// Gradients by variable, from [`Tape::backward`] of one tape.
pub struct Gradients {
    tape: usize,
    by_id: HashMap<usize, Tensor>,
}

impl Gradients {
    /// The gradient of `var`; `None` if the loss does not depend on it, or if `var`
    /// belongs to another tape.
    pub fn get(&self, var: &Var) -> Option<&Tensor> {
        if var.tape != self.tape {
            return None;
        }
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

    fn var(&self, value: Tensor, requires_grad: bool) -> Var {
        Var { id: fresh(&NEXT_VAR), tape: self.id, value, requires_grad }
    }

    fn keeps(&self, inputs: &[&Var]) -> bool {
        !self.inference && inputs.iter().any(|v| v.requires_grad)
    }

    fn push(&mut self, inputs: &[&Var], outputs: &[Var], rule: Rule) {
        self.nodes.push(Node {
            inputs: inputs.iter().map(|v| v.id).collect(),
            needs: inputs.iter().map(|v| v.requires_grad).collect(),
            outputs: outputs.iter().map(|v| v.id).collect(),
            rule,
        });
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
        self.var(value, requires_grad && !self.inference)
    }

    /// Records an op's output. `backward` is called only if the node is kept: on a
    /// recording tape, when some input requires gradients.
    pub fn record<B: Backward + 'static>(&mut self, inputs: &[&Var], output: Tensor, backward: impl FnOnce() -> B) -> Var {
        let keep = self.keeps(inputs);
        let var = self.var(output, keep);
        if keep {
            self.push(inputs, std::slice::from_ref(&var), Rule::One(Box::new(backward())));
        }
        var
    }

    /// Records an op with several outputs, as [`record`](Self::record).
    pub fn record_many<B: BackwardMany + 'static>(&mut self, inputs: &[&Var], outputs: Vec<Tensor>, backward: impl FnOnce() -> B) -> Vec<Var> {
        let keep = self.keeps(inputs);
        let vars: Vec<Var> = outputs.into_iter().map(|t| self.var(t, keep)).collect();
        if keep {
            self.push(inputs, &vars, Rule::Many(Box::new(backward())));
        }
        vars
    }

    /// Records the backward of every node that leads to `loss` (a one-element
    /// tensor), seeded with d loss = 1. Consumes the tape: the tensors its nodes saved
    /// are released once the gradients are recorded.
    pub fn backward(self, rec: &mut Recorder<'_>, loss: &Var) -> Result<Gradients> {
        if loss.value.numel() != 1 || loss.value.dtype() != DType::F32 {
            return Err(mismatch("backward", "the loss", "one f32 value", Value::tensor(&loss.value)));
        }
        if !loss.requires_grad {
            return Err(Error::InvalidArgument("backward: the loss does not depend on anything that requires gradients".into()));
        }
        if loss.tape != self.id {
            return Err(Error::Internal("backward: the loss was recorded on another tape".into()));
        }
        let mut grads = Gradients { tape: self.id, by_id: HashMap::new() };
        let seed = rec.tensor(loss.value.dims(), DType::F32)?;
        ops::fill::fill(rec, &seed, 1.0)?;
        grads.by_id.insert(loss.id, seed);
        for node in self.nodes.into_iter().rev() {
            // Nodes that do not lead to the loss have no output gradient.
            let grad_outputs: Vec<Option<Tensor>> = node.outputs.iter().map(|id| grads.by_id.get(id).cloned()).collect();
            let input_grads = match (&node.rule, &grad_outputs[..]) {
                (Rule::One(b), [Some(dy)]) => b.backward(rec, dy, &node.needs)?,
                (Rule::Many(b), outputs) if outputs.iter().any(Option::is_some) => b.backward(rec, outputs, &node.needs)?,
                _ => continue,
            };
            if input_grads.len() != node.inputs.len() {
                return Err(Error::Internal(format!(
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

/// Backward of a reshape: the gradient under the input's shape (the same buffer).
struct ReshapeBackward {
    dims: Vec<usize>,
}

impl Backward for ReshapeBackward {
    fn backward(&self, _rec: &mut Recorder<'_>, dy: &Tensor, _needs: &[bool]) -> Result<Vec<Option<Tensor>>> {
        Ok(vec![Some(dy.reshape(&self.dims)?)])
    }
}

/// `x` under another shape with as many elements, on the tape: shares the buffer and
/// records no kernel, in either direction.
pub fn reshape_var(tape: &mut Tape, x: &Var, dims: &[usize]) -> Result<Var> {
    let y = x.value().reshape(dims)?;
    Ok(tape.record(&[x], y, || ReshapeBackward { dims: x.value().dims().to_vec() }))
}
