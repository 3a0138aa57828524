"""lqigdg code generation pipeline: spec -> design -> quantise -> render -> write."""
