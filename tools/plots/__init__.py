"""All plotting (matplotlib, headless Agg backend selected here once): curves, controller figures, simulation figures, the identification and diagnosis reports."""
