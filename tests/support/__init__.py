"""What the tests share: boards and links in process, fixtures, runners, the realtime check."""
