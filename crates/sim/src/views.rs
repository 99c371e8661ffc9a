//! Camera placement: the default view and random views around it (being built).
