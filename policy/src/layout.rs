//! Named offsets into one flat parameter buffer (the gradient buffer shares the layout).

use rand::Rng;

/// How one parameter tensor is initialised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Orthogonal (PyTorch `orthogonal_`) times the gain; for weights `[out, in]`.
    Orthogonal(f32),
    /// All zeros (biases).
    Zeros,
    /// All ones (LayerNorm gains).
    Ones,
    /// Independent normal samples with this standard deviation (embeddings).
    Normal(f32),
}

/// One named tensor of the layout.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamEntry {
    /// Dotted name, e.g. `gnn.conv1.query.weight` (PyTorch-like).
    pub name: String,
    /// Offset of the first element in the flat buffer.
    pub offset: usize,
    /// Shape, row-major (weights are `[out, in]` as in PyTorch).
    pub shape: Vec<usize>,
    /// Initialisation rule.
    pub init: Init,
}

impl ParamEntry {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The element range in the flat buffer.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// Ordered list of named tensors packed back to back in one flat `[f32]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParamLayout {
    entries: Vec<ParamEntry>,
    len: usize,
}

impl ParamLayout {
    /// An empty layout.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a tensor and returns its offset. Tensors added one after the
    /// other are adjacent in memory (stacked weights can be multiplied at once).
    pub fn add(&mut self, name: impl Into<String>, shape: &[usize], init: Init) -> usize {
        let offset = self.len;
        let e = ParamEntry { name: name.into(), offset, shape: shape.to_vec(), init };
        self.len += e.len();
        self.entries.push(e);
        offset
    }

    /// Total number of parameters.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when the layout holds no parameters.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// All tensors in layout order.
    pub fn entries(&self) -> &[ParamEntry] {
        &self.entries
    }

    /// The tensor with this name.
    pub fn get(&self, name: &str) -> Option<&ParamEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// Initialises every tensor of `params` (length [`Self::len`]) by its rule.
    pub fn init(&self, params: &mut [f32], rng: &mut impl Rng) {
        assert_eq!(params.len(), self.len, "ParamLayout::init: buffer length");
        for e in &self.entries {
            let dst = &mut params[e.range()];
            match e.init {
                Init::Zeros => dst.fill(0.0),
                Init::Ones => dst.fill(1.0),
                Init::Normal(std) => {
                    for v in dst.iter_mut() {
                        *v = std * crate::init::standard_normal(rng);
                    }
                }
                Init::Orthogonal(gain) => {
                    let rows = e.shape[0];
                    let cols = e.len() / rows.max(1);
                    crate::init::orthogonal(dst, rows, cols, gain, rng);
                }
            }
        }
    }
}
