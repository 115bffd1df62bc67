//! The laws of a batch: built in, or made for each run by a factory.

use super::table::LawName;
use crate::control::{make_controller, Controller, LawKind, Setup};

/// Makes a fresh law for each run of a batch from the scene's [`Setup`].
pub type LawFactory = std::sync::Arc<dyn Fn(&Setup) -> Box<dyn Controller> + Send + Sync>;

/// A law of a batch: built in, or made for each run by a factory (a law written outside the
/// crate, such as a Python law) under a name of its own.
#[derive(Clone)]
pub enum BatchLaw {
    /// A built-in law.
    BuiltIn(LawKind),
    /// A law made by `make` for each run, named `name` in the tables (never a built-in law's).
    External {
        /// Its name in the tables and run folders.
        name: String,
        /// Makes the law of one run.
        make: LawFactory,
    },
}

impl BatchLaw {
    /// The law's name in the tables.
    pub fn name(&self) -> &str {
        match self {
            BatchLaw::BuiltIn(k) => k.name(),
            BatchLaw::External { name, .. } => name,
        }
    }

    /// Its name as a row of `runs.csv` holds it.
    pub fn law_name(&self) -> LawName {
        match self {
            BatchLaw::BuiltIn(k) => LawName::BuiltIn(*k),
            BatchLaw::External { name, .. } => LawName::External(name.clone()),
        }
    }

    /// A fresh law for one run.
    pub(super) fn controller(&self, setup: &Setup) -> Box<dyn Controller> {
        match self {
            BatchLaw::BuiltIn(k) => make_controller(*k, setup),
            BatchLaw::External { make, .. } => make(setup),
        }
    }
}

impl From<LawKind> for BatchLaw {
    fn from(k: LawKind) -> Self {
        BatchLaw::BuiltIn(k)
    }
}

impl std::fmt::Debug for BatchLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BatchLaw::BuiltIn(k) => write!(f, "BuiltIn({})", k.name()),
            BatchLaw::External { name, .. } => write!(f, "External({name})"),
        }
    }
}
