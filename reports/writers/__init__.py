"""Writers of a suite's results record: the HTML report, JUnit XML and the Markdown summary."""
