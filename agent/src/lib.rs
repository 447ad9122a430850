//! Value rules, variable elimination by message passing, and the SCQ learner.
