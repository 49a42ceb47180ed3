"""policy_export."""
