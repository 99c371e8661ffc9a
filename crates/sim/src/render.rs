//! Ray-cast RGB-D camera (being built).
