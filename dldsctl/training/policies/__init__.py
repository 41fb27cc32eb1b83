"""Policy families: each emits a k-step action sequence per decision with one log-probability."""
