//! valex learner library.
