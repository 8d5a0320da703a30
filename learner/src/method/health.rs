//! Whether an [`Algo`]'s models still learn: the optimiser steps each refused for non-finite
//! gradients (docs/design.md §2 "Bad numbers"), which end the run once too many come in a row.

use anyhow::{bail, Result};

use super::Algo;
use crate::nn::Skipped;

impl Algo {
    /// Per model (`exploit`, `explore`, `icm` or `rnd`, `intrinsic_value`, `gail`: those the
    /// method has): its skipped steps.
    pub fn skipped_steps(&self) -> Vec<(&'static str, Skipped)> {
        let mut out = vec![("exploit", self.exploit.skipped())];
        out.extend(self.explore.as_ref().map(|pe| ("explore", pe.skipped())));
        out.extend(self.curiosity.as_ref().map(|c| (c.name(), c.skipped())));
        out.extend(self.bonus.as_ref().and_then(|b| b.critic()).map(|v| ("intrinsic_value", v.skipped())));
        out.extend(self.gail.as_ref().map(|im| ("gail", im.gail.skipped())));
        out
    }

    /// Fails once a model's last `max_in_a_row` optimiser steps were all skipped: its gradients
    /// stay non-finite, so it no longer learns and the run must stop.
    pub fn check_skipped_steps(&self, max_in_a_row: u32) -> Result<()> {
        for (model, s) in self.skipped_steps() {
            if s.in_a_row >= max_in_a_row {
                bail!(
                    "{model}: the last {} optimiser steps were skipped for non-finite gradients \
                     (guard.max_skipped_steps = {max_in_a_row}; {} in all): its loss is not finite on this data \
                     (docs/design.md §2 \"Bad numbers\")",
                    s.in_a_row,
                    s.total
                );
            }
        }
        Ok(())
    }
}
